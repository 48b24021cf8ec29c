"""Drivers on highway-v0 (ContinuousAction, no traffic) with and without ``HighwayEnvAdapter``.

    python scripts/highway_v0_drivers.py --hz 1 5 15 --episodes 20

Prints, per policy frequency and driver, the episodes' frames with a corner of the car off the
road, crashes, frames with the speed outside the band in force, monitor breaches, detections,
intervened steps, acceleration clips, band switches and the speeds driven, shielded, and the
off-road frames and crashes unshielded; then the shield's cost per step
against highway-env's own step (median over the shielded steps).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayEnvAdapter

warnings.filterwarnings("ignore", message=".*is out of date.*")
DRIVERS = ("random", "full-throttle-full-lock", "brake-full-lock-right", "bang-bang")


def action(kind: str, k: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "random":
        return rng.uniform(-1, 1, 2)
    if kind == "full-throttle-full-lock":
        return np.array([1.0, 1.0])
    if kind == "brake-full-lock-right":
        return np.array([-1.0, -1.0])
    return np.array([rng.choice([-1.0, 1.0]), 1.0 if (k // 4) % 2 else -1.0])


def episode(hz: int, kind: str, seed: int, shielded: bool) -> dict:
    cfg = {"action": {"type": "ContinuousAction"}, "vehicles_count": 0, "policy_frequency": hz}
    raw = gym.make("highway-v0", config=cfg)
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter()) if shielded else raw
    env.reset(seed=seed)
    u = raw.unwrapped
    veh = u.vehicle
    lanes = u.road.network.lanes_list()
    y_lo, y_hi = min(la.start[1] for la in lanes) - 2.0, max(la.start[1] for la in lanes) + 2.0
    out = dict(steps=0, off=0, crash=0, band=0, breach=0, det=0, interv=0, acc=0, switch=0, t_env=[], t_all=[])
    out.update(v_min=math.inf, v_max=-math.inf)
    step = veh.step

    def each_frame(dt):
        step(dt)
        reach = veh.WIDTH / 2 * abs(math.cos(veh.heading)) + veh.LENGTH / 2 * abs(math.sin(veh.heading))
        out["off"] += not (y_lo <= veh.position[1] - reach and veh.position[1] + reach <= y_hi)
        band = env.adapter.speed_range() if shielded else (-math.inf, math.inf)  # the band in force this step
        out["band"] += not (band[0] <= veh.speed <= band[1])
        out["v_min"], out["v_max"] = min(out["v_min"], veh.speed), max(out["v_max"], veh.speed)

    veh.step = each_frame
    inner = raw.step
    rng = np.random.default_rng(seed)

    def timed(a):
        t = time.perf_counter()
        r = inner(a)
        out["t_env"].append(time.perf_counter() - t)
        return r

    raw.step = timed
    k = 0
    while True:
        t = time.perf_counter()
        _, _, term, trunc, info = env.step(action(kind, k, rng).astype(np.float32))
        out["t_all"].append(time.perf_counter() - t)
        k += 1
        out["steps"] += 1
        out["crash"] += bool(veh.crashed)
        if shielded:
            sh = info["shield"]
            out["breach"] += sh["assumption_breach"]
            out["det"] += sh["detection"]
            out["interv"] += sh["intervened"]
            out["acc"] += sh["acceleration_clipped"]
            out["switch"] += sh["design_switched"]
        if term or trunc:
            return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hz", type=int, nargs="+", default=[1, 5, 15], help="policy frequencies (Hz)")
    p.add_argument("--episodes", type=int, default=20, help="episodes per driver (seeds 0..)")
    args = p.parse_args(argv)
    if args.episodes < 1 or any(h not in (1, 3, 5, 15) for h in args.hz):
        print("error: --episodes must be >= 1 and --hz divide 15 (1, 3, 5, 15)", file=sys.stderr)
        return 2
    print(
        "| Hz | driver | episodes × steps | shielded: off-road frames, crashes, band frames, breaches "
        "| detections, intervened, acc. clipped, band switches | speeds (m/s) | unshielded: off-road frames, crashes |"
    )
    print("|---|---|---|---|---|---|---|")
    costs = {}
    for hz in args.hz:
        for kind in DRIVERS:
            s = [episode(hz, kind, seed, True) for seed in range(args.episodes)]
            n = [episode(hz, kind, seed, False) for seed in range(args.episodes)]

            def tot(rows, key):
                return sum(r[key] for r in rows)

            print(
                f"| {hz} | {kind} | {args.episodes} × {s[0]['steps']} | {tot(s, 'off')}, {tot(s, 'crash')}, "
                f"{tot(s, 'band')}, {tot(s, 'breach')} | {tot(s, 'det')}, {tot(s, 'interv')}, {tot(s, 'acc')}, "
                f"{tot(s, 'switch')} | {min(r['v_min'] for r in s):.1f}-{max(r['v_max'] for r in s):.1f} | "
                f"{tot(n, 'off')}, {tot(n, 'crash')} |",
                flush=True,
            )
            t_env = np.concatenate([r["t_env"] for r in s])
            t_all = np.concatenate([r["t_all"] for r in s])
            costs.setdefault(hz, []).append((t_all - t_env, t_env))
    print("\n| Hz | shield per step, median / p99 (ms) | highway-env's step, median (ms) | ratio of medians |")
    print("|---|---|---|---|")
    for hz, rows in costs.items():
        sh = np.concatenate([r[0] for r in rows]) * 1e3
        ev = np.concatenate([r[1] for r in rows]) * 1e3
        print(
            f"| {hz} | {np.median(sh):.2f} / {np.percentile(sh, 99):.2f} | {np.median(ev):.2f} | {np.median(sh) / np.median(ev):.2f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
