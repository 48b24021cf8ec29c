"""Time the offline RSCA design: one speed, the 16-speed grid at three levels, a cached load.

The cached load reads the disk entry as a new process does (inputs compared, checksum, Z and the
terminal sets re-certified by LP); asking again in the same process is a memo hit, shown apart.

Run: ``python benchmarks/bench_design.py`` (prints a table; ``--json`` for one JSON object).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

import rsca_gym as rg
import rsca_gym.design as design_mod

LEVELS = (1e-2, 1e-3, 1e-4)
SPEEDS = tuple(float(v) for v in range(5, 21))


def _design(args: tuple[float, float]) -> float:
    vx, d = args
    t = time.perf_counter()
    rg.design_rsca(rg.lateral_error_model(vx), d, cache=False)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=10, help="single-design repetitions")
    ap.add_argument("--workers", type=int, default=2, help="processes for the grid")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args()
    os.environ["RSCA_GYM_CACHE"] = tempfile.mkdtemp(prefix="rsca_bench_")
    single = [_design((12.0, 1e-2)) for _ in range(a.repeats)]
    grid_args = [(v, d) for v in SPEEDS for d in LEVELS]
    t = time.perf_counter()
    with ProcessPoolExecutor(a.workers) as ex:
        list(ex.map(_design, grid_args))
    grid = time.perf_counter() - t
    m = rg.lateral_error_model(12.0)
    rg.design_rsca(m, 1e-2)
    loads, memo = [], []
    for _ in range(a.repeats):
        design_mod._MEMO.clear()  # a load from disk, as a new process does (checksum and LP re-checks)
        t = time.perf_counter()
        rg.design_rsca(m, 1e-2)
        loads.append(time.perf_counter() - t)
        t = time.perf_counter()
        rg.design_rsca(m, 1e-2)  # the same design again in this process
        memo.append(time.perf_counter() - t)
    res = {
        "single_design_median_s": statistics.median(single),
        "single_design_max_s": max(single),
        "grid_48_designs_s": grid,
        "grid_workers": a.workers,
        "cached_load_median_ms": 1e3 * statistics.median(loads),
        "cached_load_p99_ms": 1e3 * float(np.percentile(loads, 99)),
        "memo_hit_median_ms": 1e3 * statistics.median(memo),
    }
    if a.json:
        print(json.dumps(res))
        return
    print(f"{'what':40s} {'value':>10s} {'target':>10s}")
    print(f"{'one design (12 m/s, 1e-2), median':40s} {res['single_design_median_s']:9.3f}s {'<= 0.5s':>10s}")
    print(f"{'one design, max of ' + str(a.repeats):40s} {res['single_design_max_s']:9.3f}s")
    print(f"{'16 speeds x 3 levels, ' + str(a.workers) + ' workers':40s} {grid:9.2f}s {'<= 20s':>10s}")
    print(f"{'cached load, median':40s} {res['cached_load_median_ms']:8.2f}ms {'<= 20ms':>10s}")
    print(f"{'cached load, p99':40s} {res['cached_load_p99_ms']:8.2f}ms")
    print(f"{'same design again in-process, median':40s} {res['memo_hit_median_ms']:8.2f}ms")


if __name__ == "__main__":
    main()
