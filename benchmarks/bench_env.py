"""Raw LaneKeepingEnv throughput on one core: steps per second without rendering (300-step
episodes on a straight road with a centring driver; and the showcase, which ends in a collision
every ~40 steps), resets included, and rgb_array frames per second.

Run: ``python benchmarks/bench_env.py`` (table) or ``--json``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.scenarios import Scenario, showcase_scenario


def steps_per_second(env: LaneKeepingEnv, n: int, render: bool = False, feedback: bool = False) -> float:
    """Steps per second over ``n`` steps, resets included; ``feedback`` steers back to the centre."""
    obs, _ = env.reset(seed=0)
    a = np.zeros(1, dtype=np.float32)
    t = time.perf_counter()
    for _ in range(n):
        if feedback:
            a[0] = -0.3 * obs[0] - 0.8 * obs[2]
        obs, _, term, trunc, _ = env.step(a)
        if render:
            env.render()
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    road = Scenario(speed=12.0, disturbance_bound=1e-2, road_length=12.0 * 0.1 * 300)  # 300-step episodes
    raw = [steps_per_second(LaneKeepingEnv(road), a.steps, feedback=True) for _ in range(a.repeats)]
    sc = showcase_scenario()  # the car hits the obstacle after ~40 steps: resets included
    with_resets = [steps_per_second(LaneKeepingEnv(sc), a.steps // 5) for _ in range(a.repeats)]
    frames = [steps_per_second(LaneKeepingEnv(sc, render_mode="rgb_array"), 2000, render=True) for _ in range(3)]
    res = {
        "env_steps_per_s_median": float(np.median(raw)),
        "env_steps_per_s_min": float(np.min(raw)),
        "showcase_with_resets_steps_per_s_median": float(np.median(with_resets)),
        "rgb_array_fps_median": float(np.median(frames)),
    }
    if a.json:
        print(json.dumps(res))
        return
    print(f"{'what':36s} {'median':>10s} {'min':>10s} {'target':>10s}")
    print(f"{'env steps/s (300-step episodes)':36s} {np.median(raw):10.0f} {np.min(raw):10.0f} {'>= 20000':>10s}")
    print(f"{'showcase, reset every ~40 steps':36s} {np.median(with_resets):10.0f} {np.min(with_resets):10.0f}")
    print(f"{'rgb_array frames/s (step+render)':36s} {np.median(frames):10.0f} {np.min(frames):10.0f}")


if __name__ == "__main__":
    main()
