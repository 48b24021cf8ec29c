"""Steps per second of the raw env and of SafetyWrapper with filter "none", "sca" and "rsca".

Same scenarios (the paper's distribution at 5 fixed speeds, all three levels), same seed, the
env's default continuous-time semantics (two rows with the paper's sampled one beside), the
Pure Pursuit driver (which heads into every obstacle, so every episode has a detection), one
core, resets included; the RSCA rows with the compiled checks and on the numpy reference. Run: ``python benchmarks/bench_wrapper.py`` or ``--json``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time

import numpy as np

from rsca_gym import SafetyWrapper, fast
from rsca_gym.agents import PurePursuit
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.scenarios import PaperScenarioSampler

SPEEDS = (5.0, 8.0, 12.0, 16.0, 20.0)


def make(filter_name: str | None, semantics: str = "continuous", numpy_path: bool = False):
    """The env, wrapped unless ``filter_name`` is None; ``numpy_path``: the shield's checks on the
    numpy reference instead of the compiled kernels (``rsca_gym.fast``)."""
    env = LaneKeepingEnv(scenario_sampler=PaperScenarioSampler(speeds=SPEEDS), constraint_semantics=semantics)
    if filter_name is None:
        return env
    with fast.reference() if numpy_path else contextlib.nullcontext():
        return SafetyWrapper(env, filter=filter_name)


def run(env, n_steps: int, seed: int = 0) -> tuple[float, float]:
    """(steps per second, share of intervened steps) over ``n_steps``, resets included."""
    pp = PurePursuit()
    obs, _ = env.reset(seed=seed)
    intervened = 0
    t = time.perf_counter()
    for _ in range(n_steps):
        obs, _, term, trunc, info = env.step(pp.predict(obs)[0])
        intervened += info.get("shield", {}).get("intervened", False)
        if term or trunc:
            obs, _ = env.reset()
    return n_steps / (time.perf_counter() - t), intervened / n_steps


def reset_times(episodes: int = 200, seed: int = 0) -> tuple[float, float]:
    """Median per-episode reset (ms) with one design (12 m/s, d = 1e-2, the paper's family): the
    filter's ``reset`` alone (a new schedule) and the wrapper's (env reset included)."""
    env = SafetyWrapper(LaneKeepingEnv(scenario_sampler=PaperScenarioSampler(speeds=(12.0,), level=1e-2)))
    env.reset(seed=seed)  # the design and its problems, once
    timed: list[float] = []
    orig = type(env.filter).reset

    def timing(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return orig(self, *args, **kwargs)
        finally:
            timed.append(time.perf_counter() - t0)

    whole = []
    type(env.filter).reset = timing
    try:
        for ep in range(episodes):
            t0 = time.perf_counter()
            env.reset(seed=seed + 1 + ep)
            whole.append(time.perf_counter() - t0)
    finally:
        type(env.filter).reset = orig
    return 1e3 * float(np.median(timed)), 1e3 * float(np.median(whole))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    for f in ("rsca", "sca"):  # warm the design cache so no row pays for a design
        for sem in ("continuous", "sampled"):
            run(make(f, sem), 2000)
    res = {}
    rows = [("raw env", None, "continuous", False), ("none", "none", "continuous", False)]
    rows += [("sca", "sca", "continuous", False), ("rsca", "rsca", "continuous", False)]
    rows += [("rsca numpy", "rsca", "continuous", True), ("raw sampled", None, "sampled", False)]
    rows += [("rsca sampled", "rsca", "sampled", False), ("rsca sampled numpy", "rsca", "sampled", True)]
    runs: dict[str, list] = {name: [] for name, *_ in rows}
    for _ in range(a.repeats):  # the rows interleaved, so a slow spell of the machine hits all of them
        for name, f, sem, numpy_path in rows:
            runs[name].append(run(make(f, sem, numpy_path), a.steps))
    for name, r in runs.items():
        res[name] = {"steps_per_s": float(np.median([x[0] for x in r])), "intervened_share": r[0][1]}
    res["reset_ms"] = dict(zip(("filter", "wrapper"), reset_times(), strict=True))
    if a.json:
        print(json.dumps(res))
        return
    raw = res["raw env"]["steps_per_s"]
    print(f"{'what':12s} {'steps/s':>10s} {'/ raw env':>10s} {'intervened':>11s}")
    for name, v in res.items():
        if name == "reset_ms":
            continue
        print(
            f"{name:12s} {v['steps_per_s']:10.0f} {v['steps_per_s'] / raw:9.2f}x {100 * v['intervened_share']:10.1f}%"
        )
    print(
        "target (issue 29): rsca >= 0.5x the raw env; 'sampled' rows: the paper's semantics (no checks between samples);"
    )
    print(f"'numpy' rows: the shield's checks on the numpy reference (compiled checks in use: {fast.enabled()})")
    r = res["reset_ms"]
    print(
        f"per-episode reset, one design: the filter's {r['filter']:.2f} ms median, the wrapper's {r['wrapper']:.2f} ms"
    )


if __name__ == "__main__":
    main()
