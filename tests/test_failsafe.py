"""Fail-safe braking (rsca_gym.failsafe): the replayed frames are the env's, the manoeuvre stops
without reversing, and a follower that only sends clear steps keeps highway-env's collision test's
early exit on every frame against leaders driven at the edges of their envelopes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rsca_gym.envelopes import CourseBound, Envelope, FrameLimits, predict_envelope, refresh_envelope
from rsca_gym.failsafe import (
    CLEAR_MARGIN,
    STANDSTILL,
    EgoFrames,
    bicycle_frames,
    clear,
    ego_frames,
    failsafe_accelerations,
    largest_clear,
    stopping_brake,
)

LIM = FrameLimits(dt=1 / 15, acc_max=6.0, speed_min=-40.0, speed_max=40.0)
COURSE = CourseBound(np.array([19.63]), np.array([math.cos(math.pi / 4)]), np.array([math.cos(1.5)]))
G = math.sqrt(5.0**2 + 2.0**2)  # the two half diagonals of highway-env's 5 m x 2 m cars


def applied(entry: float) -> float:
    """highway-v0's ``utils.lmap`` of a clipped action entry onto [-5, 5] m/s²."""
    entry = min(max(float(entry), -1.0), 1.0)
    return -5.0 + (entry - (-1)) * (5.0 - -5.0) / (1 - (-1))


def entry_of(a: float) -> float:
    return min(max((a + 5.0) * 2.0 / 10.0 - 1.0, -1.0), 1.0)


@settings(max_examples=200, deadline=None)
@given(v0=st.floats(0.0, 40.0), frames=st.sampled_from([1, 3, 15]), b=st.floats(0.5, 5.0))
def test_stopping_brake_ends_at_standstill_without_reversing(v0, frames, b):
    ego = EgoFrames(1 / 15, frames)
    brake = stopping_brake(b, ego)
    xs, vs, accs, stopped = failsafe_accelerations(0.0, v0, brake(v0), brake, ego, 10_000)
    assert stopped and abs(vs[-1]) <= STANDSTILL and vs.min() >= -STANDSTILL
    assert np.all(np.diff(xs) >= 0) and all(-b <= a <= 0 for a in accs)
    # no longer than braking at b needs, plus the last step
    assert len(accs) <= math.ceil(v0 / (b * frames / 15) + 1e-9) + 1


def test_ego_frames_replay_highway_env_vehicle():
    """The speeds are highway-env's own to the bit and the position bound holds on every frame,
    with headings, steering and the speed clip at MAX_SPEED."""
    hv = pytest.importorskip("highway_env")
    from highway_env.road.lane import StraightLane
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.kinematics import Vehicle

    del hv
    rng = np.random.default_rng(0)
    for trial in range(20):
        net = RoadNetwork()
        net.add_lane("a", "b", StraightLane([0, 0], [1e4, 0]))
        road = Road(net, np_random=rng)
        v0 = float(rng.uniform(0, 45)) if trial % 2 else 39.5
        car = Vehicle(road, [float(rng.uniform(0, 1e3)), 0.0], float(rng.uniform(-0.5, 0.5)), v0)
        ego = EgoFrames(1 / 15, int(rng.choice([1, 3, 15])), car.MIN_SPEED, car.MAX_SPEED)
        accs = rng.uniform(-5, 5, 8)
        x_hi, vs = ego_frames(float(car.position[0]), car.speed, accs, ego)
        j = 0
        for a in accs:
            car.act({"acceleration": float(a), "steering": float(rng.uniform(-0.3, 0.3))})
            for _ in range(ego.frames):
                car.step(ego.dt)
                j += 1
                assert car.speed == vs[j] and car.position[0] <= x_hi[j]


def test_bicycle_frames_replay_highway_env_vehicle_to_the_bit():
    pytest.importorskip("highway_env")
    from highway_env.road.lane import StraightLane
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.kinematics import Vehicle

    rng = np.random.default_rng(1)
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0, 0], [1e4, 0]))
    road = Road(net, np_random=rng)
    for _ in range(40):
        car = Vehicle(
            road, [float(rng.uniform(0, 1e3)), float(rng.uniform(-8, 8))], float(rng.uniform(-0.3, 0.3)), 39.0
        )
        ego = EgoFrames(1 / 15, int(rng.choice([1, 3, 15])), car.MIN_SPEED, car.MAX_SPEED)
        for _ in range(4):
            a, d = float(rng.uniform(-5, 5)), float(rng.choice([0.0, rng.uniform(-0.785, 0.785)]))
            want = bicycle_frames(car.position[0], car.position[1], car.heading, car.speed, a, d, ego, car.LENGTH)
            car.act({"acceleration": a, "steering": d})
            for j in range(ego.frames):
                car.step(ego.dt)
                assert tuple(want[j + 1]) == (car.position[0], car.position[1], car.heading, car.speed)
            if d == 0.0:
                assert np.all(want[:, 2] == want[0, 2])  # straight: the heading stays to the bit


def _leader_run(rng, x_l, v_l, mode):
    """A leader's acceleration per frame at the edges of LIM: hard braking from a random frame (then
    reversing), bang-bang, or braking to a stop and holding."""
    n = 400
    if mode == "brake":
        t = int(rng.integers(0, 60))
        return np.r_[np.full(t, 6.0), np.full(n - t, -6.0)]
    if mode == "bang":
        return np.repeat(rng.choice([-6.0, 6.0], n // 5 + 1), 5)[:n]
    return np.full(n, -6.0)


@pytest.mark.parametrize("frames", [1, 3, 15])
def test_follower_keeps_the_collision_tests_early_exit(frames):
    """The ego asks for full throttle at every instant; it sends ``largest_clear``'s entry; leaders
    brake at 6 m/s², reverse, go bang-bang, with the course at its bound (the least progress the
    envelope allows). On every frame at which the ego moves the centres stay further apart than
    highway-env's early exit, the fail-safe is clear at every instant (recursive feasibility), and
    some runs ride the boundary (the test can fail)."""
    rng = np.random.default_rng(frames)
    ego = EgoFrames(LIM.dt, frames)
    brake_target = stopping_brake(5.0, ego)

    def brake(v):
        return applied(entry_of(brake_target(v)))

    n_env = math.ceil(30 / 5.0 / LIM.dt) + 2 * frames  # the ego starts below 30 m/s and never speeds up past it
    closest = math.inf
    for trial in range(6 if frames == 1 else 12):
        mode = ("brake", "bang", "stop")[trial % 3]
        while True:  # a start from which braking is clear (the guarantee's premise)
            x_e, v_e = 0.0, float(rng.uniform(15, 30))
            x_l, v_l = float(rng.uniform(40, 120)), float(rng.uniform(10, 30))
            env = predict_envelope([x_l], [v_l], n_env, LIM, COURSE)
            if clear(x_e, v_e, brake(v_e), brake, ego, env, G, 0).ok:
                break
        acc_l = _leader_run(rng, x_l, v_l, mode)
        c_lo = float(COURSE.lower(np.array([v_l]))[0])
        frame = 0
        for _ in range(300 // frames):
            if frame:
                env, breach = refresh_envelope(env, [x_l], [v_l], frame, LIM, COURSE, n_frames=n_env)
                assert not breach.any()
            c_b = clear(x_e, v_e, brake(v_e), brake, ego, env, G, frame)
            assert c_b.ok, (trial, frame, c_b)  # the fail-safe stays clear at every instant
            entry, c = largest_clear(
                1.0 if v_e < 29.0 else 0.5,
                entry_of(brake_target(v_e)),
                applied,
                lambda a, x_e=x_e, v_e=v_e, env=env, frame=frame: clear(x_e, v_e, a, brake, ego, env, G, frame),
            )
            assert c.ok
            a = applied(entry)
            for _ in range(frames):  # the frames: the ego drives straight (cos 1), the leader at its course bound
                c_lo = float(COURSE.lower(np.array([v_l]))[0])
                x_e, v_e = x_e + v_e * 1.0 * LIM.dt, v_e + a * LIM.dt
                a_l = acc_l[min(frame, len(acc_l) - 1)]
                a_l = min(a_l, 40.0 - v_l) if v_l > 40 else max(a_l, -40.0 - v_l) if v_l < -40 else a_l
                x_l, v_l = x_l + v_l * c_lo * LIM.dt, v_l + a_l * LIM.dt
                frame += 1
                if abs(v_e) > STANDSTILL:
                    margin = abs(x_l - x_e) - (G + max(abs(v_e), abs(v_l)) * LIM.dt)
                    assert margin > 0, (trial, frame, margin)
                    closest = min(closest, margin)
    assert closest < (0.5 if frames < 15 else 2.0)  # the ego followed at the limit, not from afar (1 s steps: coarser)


def test_largest_clear_checks_what_it_returns():
    """Against a leader at a standstill the answer is clear itself; a leader that cannot be
    cleared gets the backup, reported not clear."""
    ego = EgoFrames(1 / 15, 3)
    target = stopping_brake(5.0, ego)

    def brake(v):
        return applied(entry_of(target(v)))

    env = predict_envelope([75.0], [0.0], 200, FrameLimits(1 / 15, 0.0, 0.0, 0.0), COURSE)
    calls = []

    def check(a):
        calls.append(a)
        return clear(0.0, 25.0, a, brake, ego, env, G, 0)

    entry, c = largest_clear(1.0, entry_of(target(25.0)), applied, check)
    assert entry_of(target(25.0)) < entry < 1.0
    assert c.ok and applied(entry) in calls  # the answer was checked itself
    assert clear(0.0, 25.0, applied(entry), brake, ego, env, G, 0).ok
    assert not clear(0.0, 25.0, applied(min(entry + 1e-6, 1.0)), brake, ego, env, G, 0).ok  # the largest
    near = predict_envelope([30.0], [0.0], 200, FrameLimits(1 / 15, 0.0, 0.0, 0.0), COURSE)
    entry, c = largest_clear(
        1.0, entry_of(target(25.0)), applied, lambda a: clear(0.0, 25.0, a, brake, ego, near, G, 0)
    )
    assert entry == entry_of(target(25.0)) and not c.ok and c.reason == "gap"


def test_clear_refuses_reversing_and_a_short_horizon():
    ego = EgoFrames(1 / 15, 15)
    brake = stopping_brake(5.0, ego)
    far = predict_envelope([1e4], [0.0], 300, FrameLimits(1 / 15, 0.0, 0.0, 0.0), COURSE)
    assert clear(0.0, 2.0, -5.0, brake, ego, far, G, 0).reason == "reverses"  # -5 for 1 s from 2 m/s
    short = predict_envelope([1e4], [0.0], 30, FrameLimits(1 / 15, 0.0, 0.0, 0.0), COURSE)
    assert clear(0.0, 30.0, 0.0, brake, ego, short, G, 0).reason == "horizon"
    none = Envelope(*(np.zeros((0, 301)) for _ in range(4)), frame0=0)
    assert clear(0.0, 30.0, 5.0, brake, ego, none, G, 0).ok
    assert CLEAR_MARGIN > 0


def test_follower_gap_against_an_independent_reckoning():
    """``follower_gap``: a follower braking on its duty behind an ego that stands, or brakes itself,
    reckoned independently (the follower's Euler frames written out, the least gap over frames at
    which either moves); a reaction at full acceleration costs gap; an ego that rolls back by
    ``creep`` after its frames costs exactly that (where the least gap is after them)."""

    from rsca_gym.failsafe import duty_frames, follower_gap

    dt, clearance = 1 / 15, 5.4
    for x_e, v_e, a_e, x_f, v_f, b_f in [(100.0, 0.0, 0.0, 0.0, 20.0, 5.0), (60.0, 25.0, -5.0, 0.0, 30.0, 6.0)]:
        n = 200
        ex, ev = [x_e], [v_e]
        for _ in range(n):  # the ego: positions first, then the speed, stopping at 0
            ex.append(ex[-1] + ev[-1] * dt)
            ev.append(max(ev[-1] + a_e * dt, 0.0))
        fx, fv, least = x_f, v_f, math.inf
        for j in range(1, n + 1):
            fx, fv_new = fx + fv * dt, max(fv - b_f * dt, 0.0)
            if max(ev[j - 1], ev[j], fv, fv_new) > 1e-6:
                least = min(least, ex[j] - fx - clearance - max(ev[j], fv_new) * dt)
            fv = fv_new
        got = follower_gap(np.array(ex), np.array(ev), 0.0, x_f, v_f, clearance, dt, b_f)
        assert abs(got - least) < 1e-9, (got, least)
        xs, vs = duty_frames(x_f, v_f, 5, dt, b_f)
        assert np.allclose(vs, np.maximum(v_f - b_f * dt * np.arange(6), 0.0)) and xs[1] == x_f + v_f * dt
        assert follower_gap(np.array(ex), np.array(ev), 0.0, x_f, v_f, clearance, dt, b_f, 6, 6.0) < got
    # an ego standing from the start: its creep is subtracted where the follower ends
    stand = np.full(3, 100.0), np.zeros(3)
    a, b = (follower_gap(*stand, c, 0.0, 20.0, clearance, dt, 5.0) for c in (0.0, 0.25))
    assert abs((a - b) - 0.25) < 1e-12
    with pytest.raises(ValueError, match="b_f"):
        follower_gap(*stand, 0.0, 0.0, 20.0, clearance, dt, 0.0)
