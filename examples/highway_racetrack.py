"""Shield an agent on highway-env's ``racetrack-v1``: with and without the shield, with and without traffic.

Run: ``python examples/highway_racetrack.py [--frequencies 5 15] [--episodes 3] [--steps 300]``
(about 10 min on 2 cores)

One line wraps the env, ``SafetyWrapper(gym.make("racetrack-v1"), adapter=HighwayRacetrackAdapter())``:
at racetrack-v1's default 5 Hz policy (three simulation frames per action) and at 15 Hz the
adapter uses the model fitted for that configuration (README). racetrack-v1 is racetrack-v0's
road (one track digest, the same fits) with highway-env's neighbour search across connected lanes. The table counts, per frequency,
driver and setting, the steps and the simulation *frames* the car spent off the road, the crashes
(highway-env checks them on every frame), the steps the shield overrode the driver, and the
assumption breaches it reported (an IDM car that leaves its declared lane or speed range, e.g.
braking for the shielded car ahead of it; the guarantee holds only while none is reported).
"""

from __future__ import annotations

import argparse
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers racetrack-v1)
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


def _count_frames(env, out: dict) -> None:
    """Count the ego's frames, and those off the road (its ``step`` runs once per frame)."""
    veh = env.unwrapped.vehicle
    step = veh.step

    def each_frame(dt):
        step(dt)
        out["frames"] += 1
        out["off_frames"] += not veh.on_road

    veh.step = each_frame


def run(kind: str, shielded: bool, frequency: int, traffic: int, episodes: int, steps: int, seed: int) -> dict:
    env = gym.make("racetrack-v1", config={"policy_frequency": frequency, "other_vehicles": traffic})
    if shielded:
        env = SafetyWrapper(env, adapter=HighwayRacetrackAdapter())
    act = driver(kind, np.random.default_rng(seed))
    out = {"steps": 0, "off": 0, "frames": 0, "off_frames": 0, "crashes": 0, "ended": 0, "intervened": 0}
    out["breaches"] = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        _count_frames(env, out)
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
    p.add_argument("--frequencies", type=int, nargs="+", default=[5, 15], help="policy frequencies (default 5 15)")
    p.add_argument("--episodes", type=int, default=3, help="episodes per row (default 3)")
    p.add_argument("--steps", type=int, default=300, help="steps per episode (default 300)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    if a.steps < 1:
        p.error(f"--steps must be >= 1, got {a.steps}")
    if any(f not in (5, 15) for f in a.frequencies):
        p.error(f"--frequencies: fits are shipped for 5 and 15 Hz, got {a.frequencies}")
    warnings.simplefilter("ignore")  # the monitor's one-time warnings (the breaches are counted)
    print(f"{a.episodes} episodes of up to {a.steps} steps per row")
    head = (
        f"{'Hz':>3} {'driver':<12}{'traffic':>8}{'shield':>8}{'steps':>7}{'off road':>9}{'frames':>8}"
        f"{'off-road frames':>16}{'crashes':>8}{'ended':>6}{'intervened':>11}{'breaches':>9}"
    )
    print(head)
    print("-" * len(head))
    for frequency in a.frequencies:
        for traffic in (0, 3):
            for kind in ("random", "adversarial"):
                for shielded in (False, True):
                    r = run(kind, shielded, frequency, traffic, a.episodes, a.steps, a.seed)
                    print(
                        f"{frequency:>3} {kind:<12}{traffic:>8}{'rsca' if shielded else 'none':>8}{r['steps']:>7}"
                        f"{r['off']:>9}{r['frames']:>8}{r['off_frames']:>16}{r['crashes']:>8}{r['ended']:>6}"
                        f"{r['intervened']:>11}{r['breaches']:>9}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
