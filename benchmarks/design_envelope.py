"""Measure the design envelope: for which (speed, disturbance level, curvature bound) the
terminal sets exist. Prints a Markdown table (the README's envelope table comes from here).

Run: ``python benchmarks/design_envelope.py``
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import rsca_gym as rg
from rsca_gym.design import DesignEnvelopeError

CURVATURES = (1 / 1000, 1 / 500, 1 / 200, 1 / 100, 1 / 50)
LEVELS = (1e-2, 1e-3, 1e-4)


def _largest_curvature(args: tuple[float, float, bool]) -> str:
    vx, d, ff = args
    ok = None
    for kappa in CURVATURES:
        try:
            rg.design_rsca(rg.lateral_error_model(vx), d, curvature_bound=kappa, curvature_feedforward=ff, cache=False)
            ok = kappa
        except DesignEnvelopeError:
            break
    return "none" if ok is None else f"1/{round(1 / ok)}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--feedforward", action="store_true", help="terminal law with curvature feedforward")
    a = ap.parse_args()
    speeds = [float(v) for v in range(5, 21)]
    grid = [(v, d, a.feedforward) for v in speeds for d in LEVELS]
    with ProcessPoolExecutor(a.workers) as ex:
        res = dict(zip(grid, ex.map(_largest_curvature, grid), strict=True))
    print("Largest curvature bound |kappa| (1/m) tested (1/1000, 1/500, 1/200, 1/100, 1/50) with terminal sets:\n")
    print("| vx (m/s) | " + " | ".join(f"d = {d:g}" for d in LEVELS) + " |")
    print("|---|" + "---|" * len(LEVELS))
    for v in speeds:
        print(f"| {v:g} | " + " | ".join(res[(v, d, a.feedforward)] for d in LEVELS) + " |")


if __name__ == "__main__":
    main()
