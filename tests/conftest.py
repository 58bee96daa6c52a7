"""The suite's order: the unit tests first, so a broken core fails in the first minute, then the end-to-end modules,
the longest first. `make test` runs two pytest-xdist workers, one module to a worker at a time (`--dist loadscope`,
which keeps each module's fixtures single); starting the long modules first keeps one of them from ending the run
alone on one core while the other idles."""

from __future__ import annotations

import pytest

# Seconds each module took in a fresh clone's `make test` (pytest --durations, 2 cores, little steal), longest first.
# Only the order matters: an end-to-end module missing here runs after these.
LONGEST_FIRST = (
    "test_e2e_scenarios",  # ~230 s: the eight, the parking case, the four hard cases of the report, resim
    "test_soak",  # ~100 s: the 60 s soak
    "test_vcan",  # ~65 s: the SocketCAN suite in the VM
    "test_e2e_stall",  # ~55 s
    "test_e2e_faults",  # ~55 s
    "test_e2e_motor_faults",  # ~40 s
    "test_two_hosts",  # ~35 s
    "test_e2e",  # ~30 s
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    def module(item: pytest.Item) -> str:
        return item.nodeid.partition("::")[0].rpartition("/")[2].removesuffix(".py")

    end_to_end = {module(item) for item in items if item.get_closest_marker("e2e") is not None}

    def rank(item: pytest.Item) -> tuple[int, int]:
        name = module(item)
        if name in LONGEST_FIRST:
            return (1, LONGEST_FIRST.index(name))
        return (2, 0) if name in end_to_end else (0, 0)

    items.sort(key=rank)  # stable: each module's own order is kept, and a module stays in one piece
