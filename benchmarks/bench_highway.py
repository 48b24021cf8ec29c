"""Cost of shielding highway-env's ``lane-keeping-v0`` and ``racetrack-v1``: per-step times and steps per second.

A random agent drives episodes through ``SafetyWrapper`` with ``filter="none"`` and ``"rsca"``
(same seeds). ``lane-keeping-v0``: 200-step episodes, D measured once before timing.
``racetrack-v1``: at ``policy_frequency`` 15 (one of the two shipped fits; 5 Hz is the default),
without traffic and with one IDM car, episodes cut at ``--steps``. The per-step table splits the
shielded step into its parts: the adapter's state read, the schedule (re-anchored preview; on the
racetrack also the refreshed traffic prediction), the filter's certify and highway-env's own step.
Run: ``python benchmarks/bench_highway.py [--env lane-keeping|racetrack|both] [--episodes 10]``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import highway_env  # noqa: F401  (registers lane-keeping-v0)
import numpy as np

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayLaneKeepingAdapter, HighwayRacetrackAdapter, estimate_disturbance_box

RACETRACK = {"policy_frequency": 15, "duration": 300}


def make(setting: str, filt: str, D=None) -> SafetyWrapper:
    """``setting``: "lane-keeping", "racetrack" (no traffic) or "racetrack+1" (one IDM car)."""
    if setting == "lane-keeping":
        return SafetyWrapper(gym.make("lane-keeping-v0"), filter=filt, adapter=HighwayLaneKeepingAdapter(D))
    cars = 1 if setting.endswith("+1") else 0
    env = gym.make("racetrack-v1", config={**RACETRACK, "other_vehicles": cars})
    return SafetyWrapper(env, filter=filt, adapter=HighwayRacetrackAdapter())


def run(
    setting: str, D, filt: str, episodes: int, seed: int = 0, parts_too: bool = False, max_steps: int = 200
) -> tuple[float, dict[str, list[float]]]:
    """Steps per second (resets included) and, with ``parts_too``, the per-step times of the
    parts (s; timing them costs extra work, so steps/s comes from a run without)."""
    env = make(setting, filt, D)
    ad = env.adapter
    rng = np.random.default_rng(seed)
    parts: dict[str, list[float]] = {"state": [], "schedule": [], "certify": [], "whole step": []}
    steps, t0 = 0, time.perf_counter()
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        done, n = False, 0
        while not done and n < max_steps:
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
            steps, n = steps + 1, n + 1
            done = term or trunc
    return steps / (time.perf_counter() - t0), parts


def bench(setting: str, episodes: int, max_steps: int) -> None:
    D = None
    if setting == "lane-keeping":
        D = estimate_disturbance_box(gym.make("lane-keeping-v0"), HighwayLaneKeepingAdapter(None), episodes=10, seed=0)
    # warm-up: the design and the road tables are memoised per adapter, not timed below
    run(setting, D, "rsca", 1, max_steps=min(max_steps, 50))
    sps_none, p_none = run(setting, D, "none", episodes, max_steps=max_steps)
    sps_rsca, _ = run(setting, D, "rsca", episodes, max_steps=max_steps)
    _, p_rsca = run(setting, D, "rsca", episodes, parts_too=True, max_steps=max_steps)
    print(f"== {setting} ({episodes} episodes of at most {max_steps} steps)")
    print(f"{'steps/s':24s} {'none':>10s} {'rsca':>10s} {'rsca/none':>10s}")
    print(f"{'(resets included)':24s} {sps_none:10.0f} {sps_rsca:10.0f} {sps_rsca / sps_none:9.2f}x")
    print()
    print(f"{'per step (µs)':24s} {'median':>10s} {'p99':>10s}")
    rows = [("highway-env step", p_none["whole step"])] + [(f"rsca: {k}", v) for k, v in p_rsca.items()]
    for name, v in rows:
        v = 1e6 * np.asarray(v)
        print(f"{name:24s} {np.median(v):10.0f} {np.percentile(v, 99):10.0f}")
    print("(certify: the filter's QP solve times; a shielded step also reads the state and re-anchors the preview)")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", choices=["lane-keeping", "racetrack", "both"], default="both")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--steps", type=int, default=200, help="steps per episode at most (default 200)")
    a = ap.parse_args()
    if a.episodes < 1 or a.steps < 1:
        ap.error(f"--episodes and --steps must be >= 1, got {a.episodes} and {a.steps}")
    settings = {"lane-keeping": ["lane-keeping"], "racetrack": ["racetrack", "racetrack+1"]}
    for setting in settings.get(a.env, settings["lane-keeping"] + settings["racetrack"]):
        bench(setting, a.episodes, a.steps)


if __name__ == "__main__":
    main()
