"""Can highway-v0's speed bands hand over to each other in Controller mode? (issue 26, step 5)

    python scripts/ladder_switches.py --hz 1 5 15

For each policy frequency: every adjacent pair of the default ladder (20-30 m/s), and pairs of
the bands a ladder down to 2 m/s would need (the widest half-width with a design at each speed,
across each change of width), both ways: the vertices of one band's terminal sets from which the
other band's Controller has no verified plan (``rsca_gym.switching.switch_failures``; 0 means
every terminal set lies in the neighbour's Controller domain, so a car there can always switch);
and, for the default ladder, the same for each terminal set ⊕ the tube Z. Then the Controller
domains themselves along ``--rays`` rays from a lane centre (``domain_radii``): the least and the
largest difference, over rays and adjacent bands, of the slower band's radius minus the faster's
(>= 0 everywhere would say that each slower band's domain contains the faster's along every ray
measured, so that a Controller-mode switch down the ladder cannot fail from any state the faster
band's Controller holds). Last, how many steps the terminal law needs to bring terminal set ⊕ Z
into the terminal set (``steps_into_terminal_set``): the wait before a switch that is certain.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import warnings

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayEnvAdapter
from rsca_gym.sets import EmptySetError
from rsca_gym.switching import domain_radii, steps_into_terminal_set, switch_failures

warnings.filterwarnings("ignore", message=".*is out of date.*")
# the widest half-widths (m/s) with a design below each speed (docs/highway_v0_design.md, measured)
WIDTHS = {
    1: ((3.5, 0.1), (7.5, 0.2), (np.inf, 0.5)),
    5: ((3.5, 0.1), (7.5, 0.2), (12.5, 0.5), (22.0, 1.0), (np.inf, 2.0)),
    15: ((3.5, 0.1), (7.5, 0.2), (15.0, 0.5), (22.5, 1.0), (np.inf, 2.0)),
}


def width(hz: int, c: float) -> float:
    return next(d for lim, d in WIDTHS[hz] if c < lim)


def low_pairs(hz: int) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """Neighbouring (centre, half-width) bands across each change of width and inside each width."""
    pairs = []
    for lim, d in WIDTHS[hz][:-1]:
        d2 = width(hz, lim)
        pairs.append(((lim - d, d), (lim - d + min(d, d2), d2)))
    for c in (2.2, 5.0, 10.0, 15.0):
        d = width(hz, c)
        pairs.append(((c, d), (c + d, d)))
    return pairs


def count(ad, a, b, tube: bool = False) -> tuple[int, int]:
    """Failures both ways and the vertices tried (``tube``: of each terminal set ⊕ the tube Z)."""
    fails = tried = 0
    for src, dst in ((a, b), (b, a)):
        z = len(src.Z.vertices()) if tube else 1
        tried += z * sum(len(T.vertices()) for T in src.terminal_sets.values())
        fails += len(switch_failures(src, dst, ad._episode_of(dst, 0).schedule, tube=tube))
    return fails, tried


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hz", type=int, nargs="+", default=[1, 5, 15])
    p.add_argument("--rays", type=int, default=36, help="rays per band for the domains (default 36)")
    a = p.parse_args(argv)
    if a.rays < 1:
        print(f"error: --rays must be >= 1, got {a.rays}", file=sys.stderr)
        return 2
    domains = []
    waits_all = []
    for hz in a.hz:
        if hz not in WIDTHS:
            print(f"error: --hz must be one of {sorted(WIDTHS)}, got {hz}", file=sys.stderr)
            return 2
    print(
        "| Hz | bands | pairs | terminal-set vertices tried | from which the neighbour cannot start "
        "| the same for terminal set ⊕ tube Z |"
    )
    print("|---|---|---|---|---|---|")
    for hz in a.hz:
        config = {"action": {"type": "ContinuousAction"}, "vehicles_count": 0, "policy_frequency": hz}
        env = gym.make("highway-v0", config=config)
        ad = HighwayEnvAdapter()
        SafetyWrapper(env, adapter=ad).reset(seed=0)
        js = [(c, j) for j, c in ad.ladder()]
        designs = [ad.band_design(env, j) for _, j in js]
        fails = tried = tfails = ttried = 0
        for x, y in itertools.pairwise(designs):
            f, t = count(ad, x, y)
            fails, tried = fails + f, tried + t
            f, t = count(ad, x, y, tube=True)
            tfails, ttried = tfails + f, ttried + t
        band = ad.speed_range()[1] - ad.centre()
        centres = f"centres {js[0][0]:g}-{js[-1][0]:g}"
        print(
            f"| {hz} | default ladder ±{band:g} m/s, {centres} | {len(js) - 1} | {tried} | {fails} | {tfails} of {ttried} |"
        )
        fails = tried = n = 0
        none = []
        for (c1, d1), (c2, d2) in low_pairs(hz):
            try:
                x, y = ad.design_for(env, d1, c1), ad.design_for(env, d2, c2)
            except EmptySetError:
                none.append(f"{c1:g}±{d1:g} / {c2:g}±{d2:g}")
                continue
            f, t = count(ad, x, y)
            fails, tried, n = fails + f, tried + t, n + 1
        gaps = f" (no design: {', '.join(none)})" if none else ""
        domains.append((hz, ray_differences(ad, designs, a.rays)))
        waits = [steps_into_terminal_set(d, name) for d in designs for name in d.terminal_sets]
        waits_all.append((hz, waits, ad.frames(env) * ad._dt(env)))
        print(f"| {hz} | sample pairs below the ladder, from 2 m/s{gaps} | {n} | {tried} | {fails} | – |")
        env.close()
    print("\n| Hz | rays | slower band's domain radius minus the faster's: least, largest (share of X's half-widths) |")
    print("|---|---|---|")
    for hz, (lo, hi) in domains:
        print(f"| {hz} | {a.rays} | {lo:.2e}, {hi:.2e} |")
    print(
        "\n| Hz | steps under the terminal law from terminal set ⊕ Z into the set (bands × lanes of the default ladder) | seconds |"
    )
    print("|---|---|---|")
    for hz, waits, T in waits_all:
        if any(w is None for w in waits):
            print(f"| {hz} | {sum(w is None for w in waits)} of {len(waits)} never within 500 steps | – |")
            continue
        print(f"| {hz} | {min(waits)}-{max(waits)} ({len(waits)}) | {min(waits) * T:.2f}-{max(waits) * T:.2f} |")
    return 0


def ray_differences(ad, designs, rays: int) -> tuple[float, float]:
    """min and max over rays and adjacent bands (in speed order) of the slower's radius minus the faster's."""
    X = designs[0].X
    scale = (X.ub - X.lb) / 2
    theta = np.linspace(0.0, 2 * np.pi, rays, endpoint=False)
    dirs = np.c_[np.cos(theta), np.sin(theta)] * scale
    origin = np.array([designs[0].safe_references["lane1"][0], 0.0])
    radii = [domain_radii(d, ad._episode_of(d, 0).schedule, origin, dirs, iters=30) for d in designs]
    diffs = np.concatenate([slow - fast for slow, fast in itertools.pairwise(radii)])
    return float(diffs.min()), float(diffs.max())


if __name__ == "__main__":
    sys.exit(main())
