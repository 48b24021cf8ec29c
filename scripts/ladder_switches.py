"""Can highway-v0's speed bands hand over to each other in Controller mode? (issue 26, step 5)

    python scripts/ladder_switches.py --hz 1 5 15

For each policy frequency: every adjacent pair of the default ladder (20-30 m/s), and pairs of
the bands a ladder down to 2 m/s would need (the widest half-width with a design at each speed,
across each change of width), both ways: the vertices of one band's terminal sets from which the
other band's Controller has no verified plan (``rsca_gym.switching.switch_failures``; 0 means
every terminal set lies in the neighbour's Controller domain, so a car there can always switch);
and, for the default ladder, the same for each terminal set ⊕ the tube Z.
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
from rsca_gym.switching import switch_failures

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
    a = p.parse_args(argv)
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
        js = sorted({ad.centre(j): j for j in range(-30, 31)}.items())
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
        print(f"| {hz} | sample pairs below the ladder, from 2 m/s{gaps} | {n} | {tried} | {fails} | – |")
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
