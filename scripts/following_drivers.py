"""Fail-safe driving in highway-v0's own traffic: drivers shielded by ``FollowingWrapper`` and not
(issue 26, step 5).

    python scripts/following_drivers.py --episodes 20 --hz 1 5

highway-v0 at its defaults (4 lanes, 50 IDM/MOBIL cars, 40 s) with ``ContinuousAction``, drivers
of ``[acceleration, steering]`` (entries in [-1, 1]): ``random`` (uniform, each step),
``lock`` (full throttle with full lock, the side switching every 2 s), ``bang`` (each entry
full on one side, switching at random every 1-3 s) and ``into_car`` (full throttle, steering
full towards the nearest other car: the adversary) and ``throttle`` (full throttle, straight: the
follower that never brakes) and ``weave`` (full throttle, changing lanes every 3 s to a random
neighbouring lane by steering at its centre line). Shielded, the wrapper's entries are sent;
unshielded, the driver's, with the same accounting. Prints, per frequency, driver and mode:
episodes, steps, steps with the footprint off the road (and with highway-env's ``on_road`` false, the
centre only; and apart, the steps in which a collision's impact moved the ego off it), lane changes (the lane under the ego's centre), collisions at fault and
not (by reason), steps changed, steps at which the fail-safe was not clear (after an unsafe
cut-in, a breach or at reset), unsafe cut-ins, envelope breaches, mean speed, and the shield's
time per step against highway-env's.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections import Counter

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np

from rsca_gym.adapters.highway.following import FollowingWrapper

warnings.filterwarnings("ignore", message=".*is out of date.*")
DRIVERS = ("random", "lock", "bang", "into_car", "throttle", "weave")


class Driver:
    """``[acceleration, steering]`` entries per policy step."""

    def __init__(self, kind: str, hz: int, seed: int) -> None:
        self.kind, self.hz, self.rng = kind, hz, np.random.default_rng(seed)
        self.k, self._hold, self._value = 0, [0, 0], [1.0, 1.0]

    def __call__(self, env) -> np.ndarray:
        self.k += 1
        if self.kind == "random":
            return self.rng.uniform(-1, 1, 2)
        if self.kind == "throttle":
            return np.array([1.0, 0.0])
        if self.kind == "weave":
            ego = env.unwrapped.vehicle
            if self._hold[0] <= 0:
                lanes = env.unwrapped.config["lanes_count"]
                lane = round(float(ego.position[1]) / 4.0)
                self._value[0] = float(4.0 * min(max(lane + self.rng.choice([-1, 1]), 0), lanes - 1))
                self._hold[0] = 3 * self.hz
            self._hold[0] -= 1
            steer = 0.15 * (self._value[0] - float(ego.position[1])) - 1.2 * float(ego.heading)
            return np.array([1.0, float(np.clip(steer / (np.pi / 4), -1.0, 1.0))])
        if self.kind == "lock":
            return np.array([1.0, 1.0 if (self.k // (2 * self.hz)) % 2 == 0 else -1.0])
        if self.kind == "bang":
            for i in range(2):
                if self._hold[i] <= 0:
                    self._value[i], self._hold[i] = -self._value[i], int(self.rng.integers(1, 4)) * self.hz
                self._hold[i] -= 1
            return np.array(self._value)
        u = env.unwrapped
        ego = u.vehicle
        others = [v for v in u.road.vehicles if v is not ego]
        near = min(others, key=lambda v: float(np.linalg.norm(v.position - ego.position)))
        return np.array([1.0, 1.0 if near.position[1] > ego.position[1] else -1.0])


def run(
    hz: int, kind: str, shielded: bool, episodes: int, seed: int, lane_changes: bool = True, reaction: float = 0.0
) -> dict:
    base = gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}, "policy_frequency": hz})
    env = FollowingWrapper(base, lane_changes=lane_changes, follower_reaction=reaction)
    out: dict = {
        "steps": 0,
        "off_road": 0,
        "centre_off": 0,
        "impact_off": 0,
        "lane_changes": 0,
        "collisions": Counter(),
    }
    out.update(at_fault=0, changed=0)
    out.update(not_clear=0, cut_ins=0, breaches=0, speed=[], shield_s=[], env_s=[])
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        driver, shield = Driver(kind, hz, seed + ep), env.shield
        y_lo, y_hi = float(shield._lanes[0, 0]), float(shield._lanes[-1, 1])
        lane, done = base.unwrapped.vehicle.lane_index, False
        while not done:
            want = driver(env)
            t0 = time.perf_counter()
            r = shield.certify(base, want)
            out["shield_s"].append(time.perf_counter() - t0)
            sent = r.action if shielded else want
            shield.record_sent(sent)
            out["changed"] += shielded and r.clipped
            out["not_clear"] += not r.clear
            out["cut_ins"] += len(r.unsafe_cut_ins)
            out["breaches"] += len(r.breaches) + r.ego_breach
            t0 = time.perf_counter()
            _, _, term, trunc, _ = base.step(np.array(sent, dtype=np.float64))
            out["env_s"].append(time.perf_counter() - t0)
            ego = base.unwrapped.vehicle
            ys = ego.polygon()[:, 1]
            out["steps"] += 1
            out["centre_off"] += not ego.on_road
            off = not (ys.min() >= y_lo and ys.max() <= y_hi)
            out["off_road"] += off and not ego.crashed
            out["impact_off"] += off and ego.crashed  # an impact moved the ego in this step
            out["lane_changes"] += ego.lane_index != lane
            lane = ego.lane_index
            out["speed"].append(float(ego.speed))
            for c in shield.account(base):
                out["collisions"][c.reason] += 1
                out["at_fault"] += c.ego_at_fault
            done = term or trunc
    env.close()
    return out


def common_parser(doc: str) -> argparse.ArgumentParser:
    """The flags every highway-v0 drivers script takes: ``--episodes``, ``--hz``, ``--drivers``, ``--seed``."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--hz", type=int, nargs="+", default=[1, 5])
    p.add_argument("--drivers", nargs="+", default=list(DRIVERS), choices=DRIVERS)
    p.add_argument("--seed", type=int, default=0)
    return p


def common_error(a: argparse.Namespace) -> str | None:
    """The one-line error for a bad value of the common flags, or ``None``."""
    if a.episodes < 1:
        return f"--episodes must be >= 1, got {a.episodes}"
    if any(h not in (1, 3, 5, 15) for h in a.hz):
        return f"--hz must divide highway-v0's 15 Hz simulation, got {a.hz}"
    return None


def reasons(collisions: Counter) -> str:
    """The collisions not at fault, by reason (a table cell)."""
    return ", ".join(f"{k} {v}" for k, v in sorted(collisions.items()) if k != "at_fault") or "0"


def timing(shield_s: list[float], env_s: list[float]) -> str:
    """The shield's median (p99) and highway-env's median time per step, in ms (two table cells)."""
    sh = np.array(shield_s) * 1e3
    return f"{np.median(sh):.1f} ({np.percentile(sh, 99):.1f}) | {np.median(env_s) * 1e3:.0f}"


def main(argv: list[str] | None = None) -> int:
    p = common_parser(__doc__)
    p.add_argument("--lane-changes", choices=("on", "off"), default="on", help="FollowingShield(lane_changes=...)")
    p.add_argument("--shield", choices=("on", "off", "both"), default="both", help="the rows to run (default both)")
    p.add_argument(
        "--follower-reaction", type=float, default=0.0, help="FollowingShield(follower_reaction=...), s (default 0)"
    )
    a = p.parse_args(argv)
    bad = common_error(a)
    if bad is None and not 0.0 <= a.follower_reaction < float("inf"):
        bad = f"--follower-reaction must be a finite number >= 0 (s), got {a.follower_reaction}"
    if bad is not None:
        print(f"error: {bad}", file=sys.stderr)
        return 2
    print(
        "| Hz | driver | shield | episodes | steps | footprint off road (centre) [after an impact] | lane changes | at fault | not at fault (reason) |"
        " changed | not clear | unsafe cut-ins | breaches | mean speed m/s | shield ms/step median (p99) |"
        " env ms/step median |"
    )
    print("|" + "---|" * 16)
    for hz in a.hz:
        for kind in a.drivers:
            for shielded in {"on": (True,), "off": (False,), "both": (True, False)}[a.shield]:
                t0 = time.perf_counter()
                o = run(hz, kind, shielded, a.episodes, a.seed, a.lane_changes == "on", a.follower_reaction)
                others = reasons(o["collisions"])
                print(
                    f"| {hz} | {kind} | {'on' if shielded else 'off'} | {a.episodes} | {o['steps']} | {o['off_road']}"
                    f" ({o['centre_off']}) [{o['impact_off']}] | {o['lane_changes']} | {o['at_fault']} | {others} | {o['changed'] if shielded else '-'} |"
                    f" {o['not_clear']} | {o['cut_ins']} | {o['breaches']} | {np.mean(o['speed']):.1f} |"
                    f" {timing(o['shield_s'], o['env_s'])} |",
                    flush=True,
                )
                print(f"  ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
