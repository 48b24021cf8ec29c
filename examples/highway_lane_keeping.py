"""Shield an agent on highway-env's ``lane-keeping-v0``: measure D, wrap, compare with no shield.

Run: ``python examples/highway_lane_keeping.py [--episodes 5] [--agent random|adversarial]``

1. ``estimate_disturbance_box`` rolls out an exploration driver and bounds the one-step mismatch
   between the shield's linear model and highway-env's simulator (times a safety margin);
2. one line wraps the env: ``SafetyWrapper(env, adapter=HighwayLaneKeepingAdapter(D))``;
3. the same agent drives with and without the shield; the table shows how close to the road edge
   (|e_y| = 4 m: the car's side on the lane marking) it came and how often the shield stepped in.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import highway_env  # noqa: F401  (registers lane-keeping-v0)
import numpy as np

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayLaneKeepingAdapter, estimate_disturbance_box


def agent(kind: str, rng: np.random.Generator):
    """Uniform random steering, or full lock towards one edge switching sides at random."""
    side = [1.0]

    def act(obs):
        if kind == "random":
            return rng.uniform(-1.0, 1.0, size=1).astype(np.float32)
        if rng.random() < 0.02:
            side[0] = -side[0]
        return np.array(side, dtype=np.float32)

    return act


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=5, help="episodes per filter (default 5)")
    p.add_argument("--agent", choices=["random", "adversarial"], default="adversarial")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()

    D = estimate_disturbance_box(gym.make("lane-keeping-v0"), HighwayLaneKeepingAdapter(None), episodes=10, seed=a.seed)
    print("measured disturbance box D (half-widths, x 1.5 margin):")
    print("  e_y {:.2e} m, de_y {:.2e} m/s, e_psi {:.2e} rad, de_psi {:.2e} rad/s".format(*D.ub))

    print(f"\n{a.agent} agent, {a.episodes} episodes of 200 steps (20 s)")
    print(f"{'filter':<8}{'max |e_y| (m)':>15}{'steps off road':>16}{'interventions':>15}{'detections':>12}")
    for filt in ("none", "rsca"):
        env = SafetyWrapper(gym.make("lane-keeping-v0"), filter=filt, adapter=HighwayLaneKeepingAdapter(D))
        act = agent(a.agent, np.random.default_rng(a.seed))
        edge = None
        max_ey, off, interventions, detections = 0.0, 0, 0, 0
        for ep in range(a.episodes):
            obs, _ = env.reset(seed=a.seed + ep)
            edge = env.adapter.constraints(env).edge_limit
            done = False
            while not done:
                obs, _, term, trunc, info = env.step(act(obs))
                e_y = abs(env.adapter.state(env)[0])
                max_ey, off = max(max_ey, e_y), off + (e_y > edge)
                done = term or trunc
            interventions += info["shield"]["episode"]["interventions"]
            detections += info["shield"]["episode"]["detections"]
        print(f"{filt:<8}{max_ey:>15.2f}{off:>16d}{interventions:>15d}{detections:>12d}")
    print(f"(on the road: |e_y| <= {edge:.1f} m)")


if __name__ == "__main__":
    main()
