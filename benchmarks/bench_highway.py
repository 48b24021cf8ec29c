"""Cost of shielding highway-env's ``lane-keeping-v0``: per-step times and steps per second.

A random agent drives 200-step episodes through ``SafetyWrapper`` with ``filter="none"`` and
``"rsca"`` (same seeds; D measured once before timing). The per-step table splits the shielded
step into its parts: the adapter's state read, the re-anchored schedule, the filter's certify
and highway-env's own step. Run: ``python benchmarks/bench_highway.py [--episodes 10]``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import highway_env  # noqa: F401  (registers lane-keeping-v0)
import numpy as np

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayLaneKeepingAdapter, estimate_disturbance_box


def run(D, filt: str, episodes: int, seed: int = 0, parts_too: bool = False) -> tuple[float, dict[str, list[float]]]:
    """Steps per second (resets included) and, with ``parts_too``, the per-step times of the
    parts (s; timing them costs extra work, so steps/s comes from a run without)."""
    env = SafetyWrapper(gym.make("lane-keeping-v0"), filter=filt, adapter=HighwayLaneKeepingAdapter(D))
    ad = env.adapter
    rng = np.random.default_rng(seed)
    parts: dict[str, list[float]] = {"state": [], "schedule": [], "certify": [], "whole step": []}
    steps, t0 = 0, time.perf_counter()
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        done = False
        while not done:
            a = rng.uniform(-1.0, 1.0, size=1).astype(np.float32)
            t = time.perf_counter()
            _, _, term, trunc, info = env.step(a)
            parts["whole step"].append(time.perf_counter() - t)
            if parts_too and filt != "none":  # time the parts again on the state just reached (not applied)
                k = env._k
                t1 = time.perf_counter()
                ad.state(env)  # the wrapper's order: state (computes the foot point), then schedule
                t2 = time.perf_counter()
                if k < ad.max_steps:
                    ad.schedule(env, k)
                    t3 = time.perf_counter()
                    parts["state"].append(t2 - t1)
                    parts["schedule"].append(t3 - t2)
                    parts["certify"].append(info["shield"]["solve_time_s"])
            steps += 1
            done = term or trunc
    return steps / (time.perf_counter() - t0), parts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    a = ap.parse_args()
    D = estimate_disturbance_box(gym.make("lane-keeping-v0"), HighwayLaneKeepingAdapter(), episodes=10, seed=0)
    run(D, "rsca", 1)  # warm-up: the design and the lane table are memoised per adapter, not timed below
    sps_none, p_none = run(D, "none", a.episodes)
    sps_rsca, _ = run(D, "rsca", a.episodes)
    _, p_rsca = run(D, "rsca", a.episodes, parts_too=True)
    print(f"{'steps/s':24s} {'none':>10s} {'rsca':>10s} {'rsca/none':>10s}")
    print(f"{'(resets included)':24s} {sps_none:10.0f} {sps_rsca:10.0f} {sps_rsca / sps_none:9.2f}x")
    print()
    print(f"{'per step (µs)':24s} {'median':>10s} {'p99':>10s}")
    rows = [("highway-env step", p_none["whole step"])] + [(f"rsca: {k}", v) for k, v in p_rsca.items()]
    for name, v in rows:
        v = 1e6 * np.asarray(v)
        print(f"{name:24s} {np.median(v):10.0f} {np.percentile(v, 99):10.0f}")
    print("(certify: the filter's QP solve times; a shielded step also reads the state and re-anchors the preview)")


if __name__ == "__main__":
    main()
