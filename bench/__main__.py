"""Run every benchmark module in ``bench/`` (or those named on the command line):
``python -m bench [NAME ...]``; ``--help`` lists the names.

Each module prints its own table; timings are medians over repeats, beside a baseline
measured in the same run, since these machines are shared and noisy.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
import time
from pathlib import Path


def main(names: list[str]) -> None:
    here = Path(__file__).resolve().parent
    # This runner itself (__main__) is no benchmark.
    available = sorted(m.name for m in pkgutil.iter_modules([str(here)]) if m.name[0] != "_")
    if {"-h", "--help"} & set(names):
        print(f"{__doc__}\nbenchmarks: {' '.join(available)}")
        return
    chosen = names or available
    unknown = sorted(set(chosen) - set(available))
    if unknown:
        raise SystemExit(f"unknown benchmark(s): {', '.join(unknown)}; have: {available}")
    for name in chosen:
        print(f"\n=== bench/{name}.py ===", flush=True)
        start = time.perf_counter()
        importlib.import_module(f"bench.{name}").main()
        print(f"--- {name}: {time.perf_counter() - start:.1f} s", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
