"""Functional core, thin shell: the pure modules import no I/O (zenoh, can, mcap, rerun) and read no clock."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE = sorted(
    [p for p in (ROOT / "stack" / "core").glob("*.py")]
    + [ROOT / "firmware_emu" / f"{n}.py" for n in ("motor", "encoder", "watchdog", "axis", "plant", "firmware")]
    + [ROOT / "bridge" / f"{n}.py" for n in ("wheel_state", "count_guard", "core", "backlog", "bus_health")]
    + [ROOT / "trundle" / "odrive" / "protocol.py"]
)
FORBIDDEN = ("zenoh", "can", "mcap", "mcap_ros2", "rerun", "time", "threading", "socket", "logging", "subprocess",
             "trundle.transport", "trundle.component", "trundle.canbus", "trundle.msgs")


def imports_of(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize("path", PURE, ids=lambda p: str(p.relative_to(ROOT)))
def test_pure_module_imports_no_io_and_reads_no_clock(path: Path) -> None:
    assert ast.get_docstring(ast.parse(path.read_text())), f"{path.name} needs a docstring saying what it owns"
    bad = {m for m in imports_of(path) for f in FORBIDDEN if m == f or m.startswith(f + ".")}
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_stack_core_depends_on_nothing_but_itself_and_numpy() -> None:
    for path in (ROOT / "stack" / "core").glob("*.py"):
        outside = {m for m in imports_of(path) if m.split(".")[0] not in
                   ("__future__", "stack", "math", "typing", "dataclasses", "collections", "numpy", "enum",
                    "functools")}
        assert not outside, f"{path.name} imports {sorted(outside)}"
