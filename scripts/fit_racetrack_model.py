"""Make the racetrack fits that ``rsca_gym/adapters/highway/racetrack_fit.py`` ships (``SHIPPED``).

For racetrack-v0 at 5 Hz (its default) and 15 Hz, without traffic: the minimax fit on 10
exploration episodes, D from 10 held-out ones (1.2 x their largest residual), the linearised
model's held-out residual beside it, and whether a tube design exists. Prints each fit as the
Python literal to paste into ``SHIPPED``.

    python scripts/fit_racetrack_model.py [--frequencies 5 15] [--episodes 10] [--steps 300]

About 4 min per frequency on 2 cores.
"""

from __future__ import annotations

import argparse
import time
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers racetrack-v0)
import numpy as np

from rsca_gym.adapters.highway import HighwayRacetrackAdapter, fit_racetrack_model
from rsca_gym.adapters.highway.common import collect_transitions
from rsca_gym.design import DesignEnvelopeError


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frequencies", type=int, nargs="+", default=[5, 15])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--steps", type=int, default=300)
    a = ap.parse_args()
    warnings.simplefilter("ignore")
    for pf in a.frequencies:
        env = gym.make("racetrack-v0", config={"policy_frequency": pf, "other_vehicles": 0})
        ad = HighwayRacetrackAdapter()
        t0 = time.perf_counter()
        fit = fit_racetrack_model(env, ad, episodes=a.episodes, held_out=a.episodes, max_steps=a.steps)
        test = collect_transitions(env, ad, None, a.episodes, 1000, a.steps)
        lin = np.max(np.abs(test.residuals(ad.linear_model(env))), axis=0)
        print(
            f"== {pf} Hz: {fit.samples[0]} fit rows, {fit.samples[1]} held-out rows, {time.perf_counter() - t0:.0f} s"
        )
        print(f"held-out max |d|: fit ±{np.round(fit.held_out_max, 5)}, linearised ±{np.round(lin, 5)}; D = ±{fit.D}")
        try:
            shield = HighwayRacetrackAdapter(fit=fit)
            shield.bind(env)
            design = shield.design(env)
            print(f"design: Z's e_y extent ±{design.Z_box.ub[0]:.4f} m, Psi {design.psi_bound[1]:.2f} rad/s")
        except DesignEnvelopeError as exc:
            print(f"no design: {exc}")
        print(repr(fit) + ",")


if __name__ == "__main__":
    main()
