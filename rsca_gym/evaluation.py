"""Scenario experiments: run (scenario, filter, controller) episodes and summarise them.

Every filter sees the *same* scenarios and the *same* disturbance sequences (common random
numbers): episode ``i`` is reset with seed ``base_seed + i`` whatever the filter or controller,
and the env draws exactly one disturbance vector per step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from .scenarios import Scenario

__all__ = [
    "CONTROLLER_NAMES",
    "WIDTH_BINS",
    "EpisodeRow",
    "Job",
    "make_controller",
    "run_job",
    "showcase_sweep",
    "summarize",
    "wilson_interval",
]

CONTROLLER_NAMES = ("pure-pursuit", "random", "adversarial", "ppo:PATH")
WIDTH_BINS = ((0.1, 0.9), (0.9, 1.7), (1.7, 2.5))  # m, obstacle width
LENGTH_BINS = ((1.0, 4.0), (4.0, 7.0), (7.0, 10.0))  # m, obstacle length


@dataclass(frozen=True)
class Job:
    """One episode to run: scenario ``index`` of the set, with a filter and a controller."""

    index: int
    scenario: Scenario
    filter: str
    controller: str
    seed: int
    disturbance_mode: str = "uniform"
    handback: str = "never"
    obstacle_speed_mode: str = "uniform"
    constraint_semantics: str = "sampled"  # the paper's (``evaluate.py`` picks per family)


@dataclass
class EpisodeRow:
    """One row of the results (JSON-ready apart from ``solve_times_s``, kept out of the JSON)."""

    scenario: int
    filter: str
    controller: str
    success: bool
    detections: int
    first_detection_step: int | None
    first_detection_distance_m: float | None
    violations: int
    max_violation_depth_m: float
    controller_failures: int
    intervened_steps: int
    steps: int
    level: float
    speed: float
    obstacle_width: float | None
    obstacle_length: float | None
    refused: bool = False
    layout: str | None = None
    obstacles: int = 1
    solve_times_s: list = field(default_factory=list, repr=False)

    def to_json(self) -> dict:
        d = asdict(self)
        d.pop("solve_times_s")
        return d


def make_controller(name: str, seed: int):
    """An operating controller by name: "pure-pursuit", "random", "adversarial" or "ppo:PATH"."""
    from .agents import AdversarialDriver, PurePursuit, RandomDriver

    if name == "pure-pursuit":
        return PurePursuit(lookahead_time=0.5)
    if name == "random":
        return RandomDriver(seed=seed)
    if name == "adversarial":
        return AdversarialDriver(+1)
    if name.startswith("ppo:"):
        from .agents.loading import load_policy

        return load_policy(name[4:])
    raise ValueError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLER_NAMES)}")


_POLICY_CACHE: dict[str, object] = {}


def run_job(job: Job, env_cache: dict | None = None) -> EpisodeRow:
    """Run one episode; ``env_cache`` (per process) keeps wrappers and their filters alive."""
    from .envs import LaneKeepingEnv
    from .schedule import InfeasibleStartError
    from .wrappers import SafetyWrapper

    cache = env_cache if env_cache is not None else {}
    if job.controller.startswith("ppo:"):
        if job.controller not in _POLICY_CACHE:
            _POLICY_CACHE[job.controller] = make_controller(job.controller, job.seed)
        ctrl = _POLICY_CACHE[job.controller]
        observe_speed = ctrl.obs_dim != 15  # a policy trained on the v0 observation gets the v0 layout
    else:
        ctrl = make_controller(job.controller, job.seed)
        observe_speed = True
    key = (
        job.filter,
        job.disturbance_mode,
        job.handback,
        job.obstacle_speed_mode,
        observe_speed,
        job.constraint_semantics,
    )
    if key not in cache:
        # violations are counted, not ended: the whole manoeuvre is followed (the Controller's
        # feasibility after a detection is the paper's measure of success)
        env = LaneKeepingEnv(
            disturbance_mode=job.disturbance_mode,
            obstacle_speed_mode=job.obstacle_speed_mode,
            observe_obstacle_speed=observe_speed,
            terminate_on_violation=False,
            constraint_semantics=job.constraint_semantics,
        )
        cache[key] = SafetyWrapper(env, filter=job.filter, handback=job.handback)
    env = cache[key]
    sc = job.scenario
    o = sc.obstacles[0] if sc.obstacles else None
    common = dict(
        scenario=job.index,
        filter=job.filter,
        controller=job.controller,
        level=sc.disturbance_bound,
        speed=sc.speed,
        obstacle_width=None if o is None else round(o.width, 9),
        obstacle_length=None if o is None else round(o.length, 9),
        layout=sc.meta.get("layout"),
        obstacles=len(sc.obstacles),
    )
    try:
        obs, _ = env.reset(seed=job.seed, options={"scenario": job.scenario})
    except InfeasibleStartError:  # the shield refuses what it cannot guarantee: a row, not a crash
        return EpisodeRow(
            success=False,
            detections=0,
            first_detection_step=None,
            first_detection_distance_m=None,
            violations=0,
            max_violation_depth_m=0.0,
            controller_failures=0,
            intervened_steps=0,
            steps=0,
            refused=True,
            **common,
        )
    violations = 0
    depth = 0.0
    times = []
    done = False
    while not done:
        action, _ = ctrl.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        sh = info["shield"]
        violations += bool(info["constraint_violation"])
        depth = max(depth, float(info.get("violation_depth_m", 0.0)))
        if sh["solve_time_s"]:
            times.append(sh["solve_time_s"])
        done = term or trunc
    ep = sh["episode"]  # the wrapper's episode counters (checked against the steps in test_wrapper)
    detections, intervened, failures, steps = (
        ep["detections"],
        ep["interventions"],
        ep["controller_failures"],
        ep["steps"],
    )
    first_step, first_dist = ep["first_detection_step"], ep["first_detection_distance_m"]
    return EpisodeRow(
        success=violations == 0 and failures == 0,
        detections=detections,
        first_detection_step=first_step,
        first_detection_distance_m=None if first_dist is None else round(float(first_dist), 9),
        violations=violations,
        max_violation_depth_m=round(depth, 9),
        controller_failures=failures,
        intervened_steps=intervened,
        steps=steps,
        solve_times_s=times,
        **common,
    )


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95 % for z = 1.96)."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _rate(count: int, n: int) -> float | None:
    """``count / n``, or ``None`` when nothing was counted (no accepted episode)."""
    return count / n if n else None


def _bin(value: float | None, bins: Sequence[tuple[float, float]]) -> str:
    if value is None:
        return "none"
    for lo, hi in bins:
        if lo <= value < hi or (hi == bins[-1][1] and value == hi):
            return f"{lo:g}-{hi:g} m"
    return "other"


def _group(rows, key: Callable) -> dict:
    out: dict = {}
    for r in rows:
        out.setdefault(key(r), []).append(r)
    return out


def summarize(rows: Sequence[EpisodeRow]) -> dict:
    """The paper's table from the per-episode rows (every number is a recount of ``rows``)."""
    summary: dict = {"by_filter_controller": {}, "earlier_intervention": {}}
    for (flt, ctl), all_rs in sorted(_group(rows, lambda r: (r.filter, r.controller)).items()):
        refused = sum(r.refused for r in all_rs)
        rs = [r for r in all_rs if not r.refused]  # every rate below is over the accepted episodes
        n = len(rs)
        succ = sum(r.success for r in rs)
        lo, hi = wilson_interval(succ, n)
        dists = [r.first_detection_distance_m for r in rs if r.first_detection_distance_m is not None]

        def failures(g) -> dict:
            return {"n": len(g), "failures": sum(not r.success for r in g)}

        by_level, by_width, by_length = (_per(rs, how, failures) for how in ("level", "width", "length"))
        steps = sum(r.steps for r in rs)
        paper_succ = sum(r.controller_failures == 0 for r in rs)
        depths = [r.max_violation_depth_m for r in rs if r.violations]
        summary["by_filter_controller"][f"{flt}/{ctl}"] = {
            "filter": flt,
            "controller": ctl,
            "scenarios": len(all_rs),
            "accepted": len(rs),
            "refused": refused,
            "refusal_rate": refused / len(all_rs),
            "refusal_ci95": list(wilson_interval(refused, len(all_rs))),
            "successes": succ,
            "success_rate": _rate(succ, n),
            "success_ci95": [lo, hi],
            "failures": len(rs) - succ,
            "failures_by_level": by_level,
            "failures_by_obstacle_width": by_width,
            "failures_by_obstacle_length": by_length,
            "intervened_share": sum(r.intervened_steps for r in rs) / max(steps, 1),
            "detections_per_scenario": _rate(sum(r.detections for r in rs), n),
            "scenarios_with_detection": sum(r.detections > 0 for r in rs),
            "first_detection_distance_m_median": float(np.median(dists)) if dists else None,
            "violations": sum(r.violations for r in rs),
            "violation_depth_m_median": float(np.median(depths)) if depths else 0.0,
            "violation_depth_m_max": float(np.max(depths)) if depths else 0.0,
            "controller_feasible_rate": _rate(paper_succ, n),  # the paper's measure of success
            "controller_feasible_ci95": list(wilson_interval(paper_succ, n)),
            "controller_failures": sum(r.controller_failures for r in rs),
            # the two measures of failure side by side, each per level and obstacle width
            "controller_infeasible": _measure(rs, lambda r: r.controller_failures > 0),
            "violated": _measure(rs, lambda r: r.violations > 0),
        }
    # RSCA vs each SCA reading: how often and by how many steps the robust Supervisor intervened earlier
    index = {(r.scenario, r.filter, r.controller): r for r in rows if not r.refused}
    for sca in ("sca", "sca-x0"):
        for ctl in sorted({r.controller for r in rows}):
            pairs = [
                (index[(s, "rsca", ctl)], index[(s, sca, ctl)])
                for (s, f, c) in index
                if f == "rsca" and c == ctl and (s, sca, ctl) in index
            ]
            if pairs:
                summary["earlier_intervention"][f"{sca}/{ctl}"] = _earlier(pairs, sca)
    return summary


def _measure(rows: Sequence[EpisodeRow], failed: Callable[[EpisodeRow], bool]) -> dict:
    """Count, rate and 95 % Wilson interval of ``failed`` over ``rows``, also per level and width."""

    def one(g) -> dict:
        k = sum(failed(r) for r in g)
        return {"n": len(g), "count": k, "rate": _rate(k, len(g)), "ci95": list(wilson_interval(k, len(g)))}

    out = one(rows)
    out["by_level"] = _per(rows, "level", one)
    out["by_obstacle_width"] = _per(rows, "width", one)
    return out


def _per(rows: Sequence[EpisodeRow], how: str, stat: Callable[[list], dict]) -> dict:
    """``stat`` of each group of ``rows`` by disturbance ``level`` (keys like "0.01"), obstacle
    ``width`` or ``length`` bin (their labels), in ascending order."""
    if how == "level":
        return {f"{lvl:g}": stat(g) for lvl, g in sorted(_group(rows, lambda r: r.level).items())}
    attr, bins = {"width": ("obstacle_width", WIDTH_BINS), "length": ("obstacle_length", LENGTH_BINS)}[how]
    return {b: stat(g) for b, g in sorted(_group(rows, lambda r: _bin(getattr(r, attr), bins)).items())}


def _earlier(pairs, sca: str) -> dict:
    """Earlier-intervention statistics of (rsca row, sca row) pairs of the same scenarios."""
    both = [(a, b) for a, b in pairs if a.first_detection_step is not None and b.first_detection_step is not None]
    earlier = [
        (a, b.first_detection_step - a.first_detection_step)
        for a, b in both
        if b.first_detection_step > a.first_detection_step
    ]
    by_steps: dict = {}
    for _, d in earlier:
        by_steps[str(d) if d <= 2 else ">2"] = by_steps.get(str(d) if d <= 2 else ">2", 0) + 1
    by_level = {f"{lvl:g}": sum(1 for a, _ in earlier if a.level == lvl) for lvl in sorted({a.level for a, _ in pairs})}
    return {
        "against": sca,
        "scenarios_compared": len(pairs),
        "both_detected": len(both),
        "rsca_earlier": len(earlier),
        "rsca_earlier_share": len(earlier) / len(pairs),
        "rsca_earlier_ci95": list(wilson_interval(len(earlier), len(pairs))),
        "rsca_earlier_by_steps": dict(sorted(by_steps.items())),
        "rsca_earlier_by_level": by_level,
        "rsca_earlier_level_shares": {k: (v / len(earlier) if earlier else 0.0) for k, v in by_level.items()},
        "same_step": sum(1 for a, b in both if a.first_detection_step == b.first_detection_step),
        "rsca_later": sum(1 for a, b in both if b.first_detection_step < a.first_detection_step),
    }


def timing_summary(rows: Sequence[EpisodeRow]) -> dict:
    """Median and p99 of the per-step solve times (µs) per filter (not part of the JSON)."""
    out = {}
    for flt, rs in sorted(_group(rows, lambda r: r.filter).items()):
        t = np.concatenate([np.asarray(r.solve_times_s) for r in rs if r.solve_times_s] or [np.zeros(0)])
        if t.size:
            out[flt] = {
                "median_us": 1e6 * float(np.median(t)),
                "p99_us": 1e6 * float(np.percentile(t, 99)),
                "steps": int(t.size),
            }
    return out


def showcase_sweep(
    widths: Sequence[float] = (0.5, 1.0, 1.5, 2.0, 2.5),
    car_lengths: Sequence[float] = (0.0, 2.0, 4.5, 6.0),
    disturbance: float = 1e-2,
    obstacle_length: float = 5.0,
    seed: int = 0,
) -> list[dict]:
    """The paper's showcase (12 m/s, obstacle 50 m ahead on the centre line, Pure Pursuit, RSCA)
    for each obstacle width and car length: the step of the first detection and the distance to
    the obstacle then, from the CoG and from the front bumper (m). Detections fall on a grid of
    ``vx ts`` = 1.2 m, so 11.3 m (the paper's) can only be matched up to that grid."""
    from .agents import PurePursuit
    from .envs import LaneKeepingEnv
    from .obstacles import Obstacle
    from .scenarios import Scenario
    from .wrappers import SafetyWrapper

    out = []
    for L in car_lengths:
        for w in widths:
            sc = Scenario(
                speed=12.0, disturbance_bound=disturbance, obstacles=(Obstacle.centered(50.0, obstacle_length, w),)
            )
            env = SafetyWrapper(
                LaneKeepingEnv(sc, car_length=L, constraint_semantics="sampled"), filter="rsca", handback="never"
            )
            obs, _ = env.reset(seed=seed)
            pp, done, k_det, s_det, violations = PurePursuit(), False, None, None, 0
            while not done:
                s_now = env.unwrapped.s
                obs, _, term, trunc, info = env.step(pp.predict(obs)[0])
                violations += bool(info["constraint_violation"])
                if info["shield"]["detection"] and k_det is None:
                    k_det, s_det = info["shield"]["k"], s_now
                done = term or trunc
            cog = None if s_det is None else 50.0 - s_det
            out.append(
                {
                    "obstacle_width_m": w,
                    "car_length_m": L,
                    "detection_step": k_det,
                    "cog_distance_m": cog,
                    "front_distance_m": None if cog is None else cog - L / 2,
                    "violations": violations,
                }
            )
    return out
