"""Refusals on the layout families of issue 24: how many are refused, and whether they could be driven.

Per family (``rsca_gym.scenarios.FAMILIES``: slalom, gap, dense, boxed-in) and scenario, with the
env's vertex disturbances (``disturbance_mode="vertex"``, same seed shielded and unshielded):

- the shielded reset (``SafetyWrapper``, RSCA, ``handback="certified"``), timed: the filter's
  ``reset`` alone (corridors, reference paths, the first Controller plan) and the wrapper's;
- refused: is it *passable*? An unshielded Pure Pursuit on the centre line, and a driver that
  follows the middle of each geometric corridor (``lane_corridors`` without the tube) with Pure
  Pursuit; passable if any of them finishes with no violation. Refused-but-passable is what the
  issue bounds (goal <= 1 %);
- accepted: an adversarial driver (towards the next obstacle, alternately bang-bang) under the
  shield; violations and Controller failures must be 0; ``certify`` time per step.

Run: ``python benchmarks/bench_refusals.py`` (300 per family: ~10-20 min on 2 cores) or
``--n 60``; ``--families slalom,gap``; ``--reference-paths never`` for the fixed terminal sets only.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field

import numpy as np

from rsca_gym import SafetyWrapper
from rsca_gym.agents import AdversarialDriver, PurePursuit, RandomDriver
from rsca_gym.agents.pure_pursuit import pure_pursuit_steering
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import BlockedRoadError, lane_corridors
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.rsca import RSCAFilter
from rsca_gym.scenarios import FAMILIES, PAPER_LEVELS
from rsca_gym.schedule import InfeasibleStartError


@dataclass
class Tally:
    n: int = 0
    refused: int = 0
    passable: int = 0
    violations: int = 0
    failures: int = 0
    steps: int = 0
    by_level: dict = field(default_factory=lambda: {lv: [0, 0] for lv in PAPER_LEVELS})  # [n, refused]
    reset_ms: list = field(default_factory=list)
    warm_ms: list = field(default_factory=list)
    certify_us: list = field(default_factory=list)
    reasons: list = field(default_factory=list)


class CorridorFollower:
    """Pure Pursuit towards the middle of one corridor's e_y bounds (``mid (T,)``, m), by step."""

    def __init__(self, mid: np.ndarray, vx: float, c: LaneConstraints, lookahead: int = 5) -> None:
        self.mid, self.vx, self.c, self.look, self.k = mid, vx, c, lookahead, 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        t = min(self.k + self.look, self.mid.shape[0] - 1)
        self.k += 1
        e_y = float(obs[0]) * self.c.edge_limit - float(self.mid[t])
        e_psi = float(obs[2]) * self.c.max_heading_error
        d = pure_pursuit_steering(e_y, e_psi, self.vx, 0.0, 0.5, 2.7)
        return np.array([np.clip(d / self.c.max_steering, -1, 1)], dtype=np.float32), state


def _run(env, driver, seed: int, sc, times: list | None = None) -> tuple[int, int, int]:
    """(violations, Controller failures, steps) of one episode."""
    obs, _ = env.reset(seed=seed, options={"scenario": sc})
    v = f = steps = 0
    done = False
    while not done:
        t0 = time.perf_counter()
        obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
        if times is not None:
            times.append((time.perf_counter() - t0) * 1e6)
        v += bool(info["constraint_violation"])
        f += bool(info.get("shield", {}).get("controller_failure", False))
        steps += 1
        done = term or trunc
    return v, f, steps


def _passable(sc, seed: int) -> bool:
    """An unshielded Pure Pursuit or corridor follower drives it with no violation."""
    raw = SafetyWrapper(LaneKeepingEnv(sc, disturbance_mode="vertex", terminate_on_violation=True), filter="none")
    if _run(raw, PurePursuit(), seed, sc)[0] == 0:
        return True
    c = LaneConstraints()
    steps = int(np.ceil(sc.length / (sc.speed * 0.1))) + 2
    try:
        alts = lane_corridors(c, 0.1, sc.speed, steps, sorted(sc.obstacles, key=lambda o: o.s), max_alternatives=64)
    except BlockedRoadError:
        return False
    for a in alts:
        mid = 0.5 * (np.clip(a.lb[:, 0], -c.edge_limit, None) + np.clip(a.ub[:, 0], None, c.edge_limit))
        if _run(raw, CorridorFollower(mid, sc.speed, c), seed, sc)[0] == 0:
            return True
    return False


def run_family(name: str, n: int, seed: int, reference_paths: str) -> Tally:
    tally = Tally()
    orig_reset = RSCAFilter.reset
    filter_ms: list[float] = []

    def timed_reset(self, x0, schedule):
        t0 = time.perf_counter()
        try:
            return orig_reset(self, x0, schedule)
        finally:
            filter_ms.append((time.perf_counter() - t0) * 1e3)

    RSCAFilter.reset = timed_reset  # type: ignore[method-assign]
    try:
        for i, sc in enumerate(FAMILIES[name](n, seed=seed)):
            env = SafetyWrapper(
                LaneKeepingEnv(sc, disturbance_mode="vertex", terminate_on_violation=False),
                handback="certified",
                filter_options={"reference_paths": reference_paths},
            )
            lv = sc.meta["level"]
            tally.n += 1
            tally.by_level[lv][0] += 1
            driver = AdversarialDriver(1 if i % 2 else -1) if i % 3 else RandomDriver(seed=i, bang_bang=True)
            try:
                v, f, steps = _run(env, driver, seed + i, sc, tally.certify_us)
            except (InfeasibleStartError, BlockedRoadError) as exc:
                tally.refused += 1
                tally.by_level[lv][1] += 1
                tally.reasons.append(str(exc)[:300])
                tally.passable += _passable(sc, seed + i)
                continue
            finally:
                if filter_ms:
                    tally.reset_ms.append(filter_ms.pop())
                filter_ms.clear()
            tally.violations += v
            tally.failures += f
            tally.steps += steps
            env.reset(seed=seed + i, options={"scenario": sc})  # the same episode again: a warm reset
            tally.warm_ms.append(filter_ms.pop())
            print(f"\r{name}: {i + 1}/{n}", end="", flush=True)
    finally:
        RSCAFilter.reset = orig_reset  # type: ignore[method-assign]
    print("\r", end="")
    return tally


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--reference-paths", default="auto", choices=("auto", "always", "never"))
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = {}
    print(
        f"{'family':9s} {'n':>4s} {'refused':>8s} {'by level 1e-2/1e-3/1e-4':>24s} {'passable':>9s} "
        f"{'viol':>5s} {'fail':>5s} {'reset med/p99 ms':>17s} {'warm med/p99 ms':>16s} {'step med/p99 us':>16s}"
    )
    for name in args.families.split(","):
        t = run_family(name, args.n, args.seed, args.reference_paths)
        lv = "/".join(f"{100 * r / max(k, 1):.0f}%" for k, r in t.by_level.values())
        rm = np.percentile(t.reset_ms, [50, 99]) if t.reset_ms else (np.nan, np.nan)
        cu = np.percentile(t.certify_us, [50, 99]) if t.certify_us else (np.nan, np.nan)
        wm = np.percentile(t.warm_ms, [50, 99]) if t.warm_ms else (np.nan, np.nan)
        print(
            f"{name:9s} {t.n:4d} {100 * t.refused / t.n:7.1f}% {lv:>24s} {100 * t.passable / t.n:8.1f}% "
            f"{t.violations:5d} {t.failures:5d} {rm[0]:8.1f}/{rm[1]:<8.1f} {wm[0]:7.1f}/{wm[1]:<8.1f} "
            f"{cu[0]:7.0f}/{cu[1]:<8.0f}"
        )
        out[name] = {
            "n": t.n,
            "refused": t.refused,
            "refused_by_level": {str(k): v for k, v in t.by_level.items()},
            "refused_but_passable": t.passable,
            "violations": t.violations,
            "controller_failures": t.failures,
            "steps": t.steps,
            "reset_ms_median_p99": [float(rm[0]), float(rm[1])],
            "warm_reset_ms_median_p99": [float(wm[0]), float(wm[1])],
            "step_us_median_p99": [float(cu[0]), float(cu[1])],
            "reasons": t.reasons[:10],
        }
    print("columns: refused = refused at reset; passable = refused although an unshielded driver passes it;")
    print("viol / fail = violations and Controller failures of the accepted episodes (adversarial drivers,")
    print("vertex disturbances); reset = the filter's reset (first of its design: problems built, Ω, checks")
    print("between samples); warm = the same episode reset again; step = the shielded env step (us).")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
