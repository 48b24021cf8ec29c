"""Shield an agent on highway-env's ``racetrack-v0``: with and without the shield, with and without traffic.

Run: ``python examples/highway_racetrack.py [--episodes 3] [--steps 300]`` (about 4 min on 2 cores)

The shield needs ``policy_frequency`` 15 (one simulation step per action): at racetrack-v0's default
5 Hz the measured model mismatch leaves no tube design, and the adapter says so (README). Then one
line wraps the env, ``SafetyWrapper(env, adapter=HighwayRacetrackAdapter())``. The table counts,
per driver and setting, the steps the car spent off the road, the crashes, the steps the shield
overrode the driver, and the assumption breaches it reported (an IDM car that leaves its declared
lane or speed range, e.g. braking for the shielded car ahead of it; the guarantee holds only while
none is reported).
"""

from __future__ import annotations

import argparse
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers racetrack-v0)
import numpy as np

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayRacetrackAdapter


def driver(kind: str, rng: np.random.Generator):
    """Uniform random steering, or full lock switching sides at random (2 % of the steps)."""
    side = [1.0]

    def act(obs):
        if kind == "random":
            return rng.uniform(-1.0, 1.0, size=1).astype(np.float32)
        if rng.random() < 0.02:
            side[0] = -side[0]
        return np.array(side, dtype=np.float32)

    return act


def run(kind: str, shielded: bool, traffic: int, episodes: int, steps: int, seed: int) -> dict:
    env = gym.make("racetrack-v0", config={"policy_frequency": 15, "other_vehicles": traffic})
    if shielded:
        env = SafetyWrapper(env, adapter=HighwayRacetrackAdapter())
    act = driver(kind, np.random.default_rng(seed))
    out = {"steps": 0, "off": 0, "crashes": 0, "ended": 0, "intervened": 0, "breaches": 0}
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        for _ in range(steps):
            obs, _, term, trunc, info = env.step(act(obs))
            veh = env.unwrapped.vehicle
            out["steps"] += 1
            out["off"] += not veh.on_road
            out["crashes"] += bool(veh.crashed)
            if shielded:
                out["intervened"] += info["shield"]["intervened"]
                out["breaches"] += info["shield"]["assumption_breach"]
            if term or trunc:
                out["ended"] += term
                break
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=3, help="episodes per row (default 3)")
    p.add_argument("--steps", type=int, default=300, help="steps per episode, 15 per second (default 300)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    if a.steps < 1:
        p.error(f"--steps must be >= 1, got {a.steps}")
    warnings.simplefilter("ignore")  # highway-env's and the monitor's one-time warnings
    print(f"{a.episodes} episodes of up to {a.steps} steps ({a.steps / 15:.0f} s) per row")
    head = f"{'driver':<12}{'traffic':>8}{'shield':>8}{'steps':>7}{'off road':>9}{'crashes':>8}{'ended':>6}{'intervened':>11}{'breaches':>9}"
    print(head)
    print("-" * len(head))
    for traffic in (0, 3):
        for kind in ("random", "adversarial"):
            for shielded in (False, True):
                r = run(kind, shielded, traffic, a.episodes, a.steps, a.seed)
                print(
                    f"{kind:<12}{traffic:>8}{'rsca' if shielded else 'none':>8}{r['steps']:>7}{r['off']:>9}"
                    f"{r['crashes']:>8}{r['ended']:>6}{r['intervened']:>11}{r['breaches']:>9}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
