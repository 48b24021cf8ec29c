"""Six bugs the default suite once let through (issue 28), each pinned by a test written as the
attacker would: boundary cases at the exact margin, observations at the edge of a prediction, an
ego whose extent matters by less than a car length, a cache entry whose LP re-check still
passes, the inner lane of the tightest curve, a collision by the rear half of the car only. Plus
the env's sample check against an independent geometric oracle (exact rectangle overlap).

``scripts/mutants.py`` plants each of these bugs (and more) and runs the relevant tests.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym import design as design_mod
from rsca_gym.corridors import _overlaps, lane_corridors
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.model import LinearModel
from rsca_gym.mpc import ARITHMETIC_MARGIN, SOLVER_MARGIN, CondensedMPC
from rsca_gym.obstacles import OCCUPANCY_MARGIN, Obstacle, predict_occupancy, refresh_occupancy
from rsca_gym.qp import QPResult
from rsca_gym.scenarios import Scenario
from rsca_gym.sets import Box

from .test_design_cache import _rebuilt, _rewrite, cache  # noqa: F401  (the fixture)


# 1 ---------------------------------------------------------------- the refresh keeps the subset
def test_a_refresh_at_the_edge_of_the_margin_stays_inside_the_old_prediction():
    """An observation inside the prediction only thanks to its 1e-6 m margin (the car went a hair
    faster than declared): the fresh prediction from it reaches past the old one at every later
    step, so only the intersection keeps the subset property the Theorem needs."""
    car = Obstacle(30.0, 4.5, -1.0, 1.0, speed=8.0, speed_range=(6.0, 10.0))
    ts, T = 0.1, 80
    occ = predict_occupancy([car], T, ts)
    t1 = 10
    edge = occ.rear_max[0, t1] - 0.25 * OCCUPANCY_MARGIN  # inside the margin, beyond the range
    new, breach = refresh_occupancy(occ, [car], np.array([edge]), t1, ts)
    assert not breach.any()
    fresh = predict_occupancy([car], T, ts, rears=np.array([edge]), t0=t1)
    assert np.any(fresh.rear_max[0, t1:] > occ.rear_max[0, t1:])  # the attack is real
    assert np.all(new.rear[0, t1:] >= occ.rear[0, t1:])
    assert np.all(new.rear_max[0, t1:] <= occ.rear_max[0, t1:])
    assert np.all(new.front[0, t1:] <= occ.front[0, t1:])
    # right after a breach the prediction restarts; the next refresh is a subset of the restarted one
    jumped, breach = refresh_occupancy(occ, [car], np.array([occ.rear_max[0, t1] + 3.0]), t1, ts)
    assert breach.all()
    t2 = t1 + 1
    near = jumped.rear[0, t2] + 0.25 * OCCUPANCY_MARGIN  # inside only thanks to the lower margin
    again, breach = refresh_occupancy(jumped, [car], np.array([near]), t2, ts)
    assert not breach.any()
    fresh = predict_occupancy([car], T, ts, rears=np.array([near]), t0=t2)
    assert np.any(fresh.rear[0, t2:] < jumped.rear[0, t2:])  # the attack is real
    assert np.all(again.rear[0, t2:] >= jumped.rear[0, t2:])
    assert np.all(again.front[0, t2:] <= jumped.front[0, t2:])


# 2 ---------------------------------------------------------------- the ego's progress interval
@pytest.mark.parametrize("swept", [False, True])
def test_an_ego_of_uncertain_progress_overlaps_wherever_its_interval_reaches(swept):
    """The ego's CoG lies in [lo, hi] at each step; an obstacle whose rear is only reached by the
    front of the car at ``hi`` (by less than a car length) overlaps, and so does one only reached
    by the car's rear at ``lo``."""
    L, T = 4.5, 6
    lo = np.arange(T) * 1.0
    hi = lo + 1.5  # 1.5 m of uncertainty
    ahead = Obstacle(lo[3] + L / 2 + 1.0, 2.0, -1.0, 1.0)  # reached by the front at hi only
    behind = Obstacle(hi[3] - L / 2 - 1.0 - 2.0, 2.0, -1.0, 1.0)  # its front reached by the rear at lo only
    on = _overlaps([ahead, behind], None, (lo, hi), 0.1, L, swept=swept)
    assert on[0, 3] and on[1, 3]
    exact = _overlaps([ahead, behind], None, lo, 0.1, L, swept=False)  # a certain progress at lo
    assert not exact[0, 3]


def test_lane_corridors_with_an_uncertain_ego_keep_clear_of_what_its_front_may_reach():
    C = rg.LaneConstraints()
    lo = np.arange(40) * 1.2
    hi = lo + 2.0
    obstacle = Obstacle(lo[20] + 2.25 + 1.0, 3.0, -1.0, 1.0)  # only the front at hi reaches it at step 20
    (a, b) = lane_corridors(C, 0.1, 12.0, 40, [obstacle], car_s=(lo, hi))
    for alt in (a, b):
        assert alt.ub[20, 0] <= -1.0 - 0.9 or alt.lb[20, 0] >= 1.0 + 0.9  # the step is constrained


# 3 ---------------------------------------------------------------- the cache checks its checksum
def test_a_cache_entry_with_one_changed_number_that_passes_the_lp_checks_is_rebuilt(cache):  # noqa: F811
    """P (the terminal cost) is not re-certified by any LP: only the checksum can tell that it
    was changed. The entry must be rebuilt (one warning), never returned."""
    d0 = rg.design_rsca(rg.lateral_error_model(12.0), 1e-2)
    (path,) = list(cache.glob("*.npz"))
    with np.load(path, allow_pickle=False) as z:
        P = z["P"].copy()
    P[0, 0] *= 1.0 + 1e-9
    _rewrite(path, P=P)
    design_mod._MEMO.clear()
    d = _rebuilt(cache)
    assert np.array_equal(d.P, d0.P) and d.fingerprint == d0.fingerprint


# 4 ---------------------------------------------------------------- verification at the margin
class _Answer:
    """A backend that returns a given z as optimal (what a solver with a loose tolerance does)."""

    def __init__(self, z: float) -> None:
        self.z = z

    def setup(self, H, G, n_bounded) -> None:
        pass

    def solve(self, f, lower, upper) -> QPResult:
        return QPResult("optimal", np.array([self.z]), 0.0)


@pytest.mark.parametrize(
    "offset, verified",
    [
        (1.5e-9, False),  # 1.5e-9 outside the raw bound
        (0.9e-9, False),  # 0.9e-9 outside it
        (0.0, False),  # on the raw bound
        (-0.5e-9, False),  # inside the raw bound by less than the arithmetic margin
        (-1.2e-9, True),  # inside by more than the arithmetic margin (but outside the posed bound)
        (-SOLVER_MARGIN, True),  # on the posed bound
    ],
)
def test_an_answer_is_verified_only_with_the_arithmetic_margin_to_spare(offset, verified):
    """A scalar integrator with |u| <= 1: the solver's u = 1 + offset."""
    model = LinearModel(np.eye(1), np.eye(1), np.zeros((1, 1)), ts=0.1)
    U = Box([-1.0], [1.0])
    mpc = CondensedMPC(
        model, 1, np.eye(1), np.eye(1), np.eye(1), U, initial_set=None, terminal_set=None, solver=_Answer(1.0 + offset)
    )
    sol = mpc.solve(np.zeros(1), np.full((1, 1), -100.0), np.full((1, 1), 100.0), np.zeros((1, 1)))
    assert sol.feasible is verified, (offset, sol.status)
    assert ARITHMETIC_MARGIN < SOLVER_MARGIN


# 5 ---------------------------------------------------------------- the racetrack envelope
def test_a_car_on_the_inner_lane_of_the_tightest_curve_stays_inside_its_speed_envelope():
    """On a curve, a car's progress along the centre line is its speed times 1 / (1 - kappa e)
    for a lane offset e on the inner side: measured here from highway-env's own lanes (a step
    of v ts along each lane, both ends projected on the track) and compared with the envelope."""
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("highway_env")
    from rsca_gym.adapters.highway import HighwayRacetrackAdapter

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = rg.SafetyWrapper(
            gym.make("racetrack-v1", config={"policy_frequency": 15, "other_vehicles": 1}),
            adapter=HighwayRacetrackAdapter(),
        )
        env.reset(seed=0)
    adapter = env.adapter
    other = next(v for v in env.unwrapped.road.vehicles if v is not env.unwrapped.vehicle)
    (envelope,) = adapter._envelopes
    v = float(other.speed) + adapter.speed_margin
    ts = adapter.policy_period(env)
    track, net = adapter.track, env.unwrapped.road.network
    worst = 0.0
    for tos in net.graph.values():
        for lanes in tos.values():
            for lane in lanes:
                for s in np.linspace(0.0, float(lane.length) - v * ts, 12):
                    a = track.project(np.asarray(lane.position(float(s), 0.0)))
                    b = track.project(np.asarray(lane.position(float(s) + v * ts, 0.0)), s_guess=a[0])
                    ds = (b[0] - a[0]) % track.length
                    worst = max(worst, ds / ts)
    assert worst > v * (1.0 + 0.5 * track.kappa_max * track.lane_width / 2)  # an inner lane is faster
    assert envelope.speed_range[1] >= worst, (envelope.speed_range, worst)


# 6 ---------------------------------------------------------------- the env's collision test
@pytest.mark.parametrize("speed", [0.0, 12.0])
def test_a_collision_by_the_rear_half_of_the_car_only_is_a_violation(speed):
    """An obstacle beside the rear half of the car only (behind its CoG, ahead of its rear
    bumper), parked or moving with the car: a violation at the sample itself."""
    L = 4.5
    obstacle = Obstacle(-L / 2 + 0.3, 1.2, -0.5, 0.5, speed=speed)  # covers [-1.95, -0.75] m
    env = LaneKeepingEnv(
        Scenario(speed=12.0, obstacles=(obstacle,), road_length=60.0),
        constraint_semantics="sampled",
        disturbance_mode=lambda rng, k, x: np.zeros(4),
    )
    _, info = env.reset(seed=0)
    assert info["constraint_violation"] and info["violation_depth_m"] > 0.0
    if speed:
        _, _, term, _, info = env.step(np.zeros(1))
        assert info["constraint_violation"] and term


def _oracle_collides(s: float, ey: float, L: float, w: float, rear: float, o: Obstacle) -> bool:
    """Two open rectangles overlap: [s - L/2, s + L/2] x [ey - w/2, ey + w/2] and the obstacle's."""
    return (s - L / 2 < rear + o.length) and (rear < s + L / 2) and (ey - w / 2 < o.y_max) and (o.y_min < ey + w / 2)


def test_the_envs_sample_check_agrees_with_an_independent_rectangle_oracle():
    """Random parked and moving obstacles around the car at random lateral offsets: the env's
    violation at a sample equals the exact overlap of the two rectangles (open sets), with the
    road edges and state bounds apart."""
    rng = np.random.default_rng(6)
    hits = misses = 0
    for trial in range(400):
        L = float(rng.choice([0.0, 2.0, 4.5]))
        speed = float(rng.choice([0.0, 6.0, 12.0]))
        o = Obstacle.centered(float(rng.uniform(-6.0, 6.0)), float(rng.uniform(0.2, 4.0)), 1.5, 0.0, speed=speed)
        env = LaneKeepingEnv(
            Scenario(speed=12.0, obstacles=(o,), road_length=40.0),
            car_length=L,
            constraint_semantics="sampled",
        )
        env.reset(seed=trial)
        env.x = np.array([rng.uniform(-3.0, 3.0), 0.0, 0.0, 0.0])
        expected = _oracle_collides(env.s, env.x[0], L, env.constraints.vehicle_width, env.obstacle_rears[0], o)
        assert env._violation() == expected, (trial, L, speed, env.x[0], env.obstacle_rears[0])
        hits += expected
        misses += not expected
    assert hits >= 50 and misses >= 50, (hits, misses)


def test_every_mutant_still_applies():
    """Each of ``scripts/mutants.py``'s planted bugs matches exactly once in its file: a refactor that
    moves the line it targets must move the mutant too (57 and 58 once rotted unnoticed)."""
    import importlib.util
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("mutants", root / "scripts" / "mutants.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("mutants", mod)  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    stale = [f"{i + 1}: {m.name}" for i, m in enumerate(mod.MUTANTS) if (root / m.path).read_text().count(m.old) != 1]
    assert stale == []
