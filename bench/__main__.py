"""Run every `bench/bench_*.py` module's `main()` (or only those named on the command line); `soak` runs the soak
(`bench.soak`, its own options after it: `python -m bench soak --duration 600`)."""

from __future__ import annotations

import importlib
import pkgutil
import sys

import bench


def main(argv: list[str]) -> int:
    if argv[:1] == ["soak"]:
        from bench import soak

        return soak.main(argv[1:])
    names = sorted(m.name for m in pkgutil.iter_modules(bench.__path__) if m.name.startswith("bench_"))
    wanted = [n for n in names if not argv or any(a in n for a in argv)]
    failed = 0
    for name in wanted:
        print(f"== {name}")
        module = importlib.import_module(f"bench.{name}")
        failed += int(module.main() or 0)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
