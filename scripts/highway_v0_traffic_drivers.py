"""highway-v0 in its own traffic under the issue's one line (issue 26): the RSCA with the fail-safe
shield as its guard, ``SafetyWrapper(gym.make("highway-v0", ...), adapter=HighwayEnvAdapter())``.

    python scripts/highway_v0_traffic_drivers.py --episodes 20 --hz 1 5

highway-v0 at its defaults (4 lanes, 50 IDM/MOBIL cars, 40 s) with ``ContinuousAction`` and the
drivers of ``following_drivers.py`` (``random``, ``lock``, ``bang``, ``into_car``, ``throttle``,
``weave``). Prints per frequency and driver: episodes, steps, simulation frames with a corner of
the ego off the road (every frame, recorded inside highway-env's road step; impacts apart),
collisions at fault and not (by reason, ``FollowingShield.account``), the share of steps the
RSCA's certificate covers, the modes (operating / backup / controller / failsafe), guard
overrides, adoptions and restarts, breaches (all; the RSCA's monitor on its steps), the mean
speed and the shield's time per step (the wrapper's step minus highway-env's) against
highway-env's.
"""

from __future__ import annotations

import sys
import time
import warnings
from collections import Counter

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np
from following_drivers import Driver, common_error, common_parser, reasons, timing

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayEnvAdapter

warnings.filterwarnings("ignore", message=".*is out of date.*")


def run(hz: int, kind: str, episodes: int, seed: int) -> dict:
    raw = gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}, "policy_frequency": hz})
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter(), timing=False)
    out: dict = {"steps": 0, "frames": 0, "off_frames": 0, "impact_frames": 0, "at_fault": 0, "certified": 0}
    out.update(collisions=Counter(), modes=Counter(), overrides=0, adopted=0, resumes=0, breaches=0)
    out.update(speed=[], shield_s=[], env_s=[])
    env_step = raw.step
    clock = {"env": 0.0}

    def timed(action):
        t0 = time.perf_counter()
        try:
            return env_step(action)
        finally:
            clock["env"] = time.perf_counter() - t0

    raw.step = timed
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        u = raw.unwrapped
        lanes = u.road.network.lanes_list()
        y_lo, y_hi = min(la.start[1] for la in lanes) - 2.0, max(la.start[1] for la in lanes) + 2.0
        road_step, frames = u.road.step, []

        def recorded(dt, road_step=road_step, frames=frames, u=u, y_lo=y_lo, y_hi=y_hi):
            road_step(dt)
            ys = u.vehicle.polygon()[:, 1]
            frames.append((not (y_lo <= ys.min() and ys.max() <= y_hi), bool(u.vehicle.crashed)))

        u.road.step = recorded
        driver, done = Driver(kind, hz, seed + ep), False
        while not done:
            t0 = time.perf_counter()
            _, _, term, trunc, info = env.step(driver(raw))
            out["shield_s"].append(time.perf_counter() - t0 - clock["env"])
            out["env_s"].append(clock["env"])
            sh = info["shield"]
            out["steps"] += 1
            out["modes"][sh["mode"]] += 1
            out["certified"] += sh["rsca_certified"]
            out["overrides"] += sh["mode"] == "failsafe" and sh["solver_status"] != "suspended"
            out["adopted"] += sh["mode"] == "failsafe" and sh["rsca_certified"]
            out["resumes"] += sh["resumed"]
            out["breaches"] += sh["assumption_breach"]
            out["speed"].append(float(u.vehicle.speed))
            for c in sh["guard"]["collisions"]:
                out["collisions"][c.reason] += 1
                out["at_fault"] += c.ego_at_fault
            done = term or trunc
        out["frames"] += len(frames)
        out["off_frames"] += sum(off and not crashed for off, crashed in frames)
        out["impact_frames"] += sum(off and crashed for off, crashed in frames)
    env.close()
    return out


def main(argv: list[str] | None = None) -> int:
    a = common_parser(__doc__).parse_args(argv)
    bad = common_error(a)
    if bad is not None:
        print(f"error: {bad}", file=sys.stderr)
        return 2
    print(
        "| Hz | driver | episodes | steps | frames off road [after an impact] | at fault | not at fault (reason) |"
        " RSCA-certified steps | operating / backup / controller / failsafe | guard overrides (adopted) | restarts |"
        " breaches | mean speed m/s | shield ms/step median (p99) | env ms/step median |"
    )
    print("|" + "---|" * 15)
    for hz in a.hz:
        for kind in a.drivers:
            t0 = time.perf_counter()
            o = run(hz, kind, a.episodes, a.seed)
            m = o["modes"]
            print(
                f"| {hz} | {kind} | {a.episodes} | {o['steps']} | {o['off_frames']} of {o['frames']} [{o['impact_frames']}] |"
                f" {o['at_fault']} | {reasons(o['collisions'])} | {100 * o['certified'] / o['steps']:.1f} % |"
                f" {m['operating']} / {m['backup']} / {m['controller']} / {m['failsafe']} |"
                f" {o['overrides']} ({o['adopted']}) | {o['resumes']} | {o['breaches']} | {np.mean(o['speed']):.1f} |"
                f" {timing(o['shield_s'], o['env_s'])} |",
                flush=True,
            )
            print(f"  ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
