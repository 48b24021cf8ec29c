"""Longitudinal envelopes (rsca_gym.envelopes): every frame sequence the limits allow stays inside,
the bound is attained, refreshing only shrinks it, and an observation outside is a breach."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rsca_gym.envelopes import CourseBound, FrameLimits, predict_envelope, refresh_envelope

LIM = FrameLimits(dt=1 / 15, acc_max=6.0, speed_min=-40.0, speed_max=40.0)
FAST = 19.63
COURSE = CourseBound(np.array([FAST]), np.array([np.cos(np.pi / 4)]), np.array([np.cos(1.5)]))


def simulate(x0, v0, acc, cos_pick, lim=LIM, course=COURSE):
    """highway-env's frames: x += v c dt (speed before the update), v += a dt, the clip outside the
    speed range as ``Vehicle.clip_actions`` does; ``cos_pick(j, v)`` in [0, 1] places c in its range."""
    x, v = float(x0), float(v0)
    xs, vs = [x], [v]
    for j, a in enumerate(acc):
        if v > lim.speed_max:
            a = min(a, lim.speed_max - v)
        elif v < lim.speed_min:
            a = max(a, lim.speed_min - v)
        lo = float(course.lower(np.array([v]))[0])
        c = lo + (1.0 - lo) * cos_pick(j, v)
        x = x + v * c * lim.dt
        v = v + a * lim.dt
        xs.append(x)
        vs.append(v)
    return np.array(xs), np.array(vs)


def inside(env, xs, vs, i=0):
    return (
        np.all(env.x_lo[i] <= xs)
        and np.all(xs <= env.x_hi[i])
        and np.all(env.v_lo[i] <= vs)
        and np.all(vs <= env.v_hi[i])
    )


@settings(max_examples=300, deadline=None)
@given(
    x0=st.floats(-1e4, 1e4),
    v0=st.floats(-45.0, 45.0),
    seed=st.integers(0, 2**31),
    style=st.sampled_from(["random", "bang", "max", "min", "switch"]),
)
def test_every_allowed_frame_sequence_stays_inside(x0, v0, seed, style):
    rng = np.random.default_rng(seed)
    F = 45
    if style == "random":
        acc, pick = rng.uniform(-6, 6, F), (lambda j, v: rng.uniform())
    elif style == "bang":
        acc, pick = rng.choice([-6.0, 6.0], F), (lambda j, v: float(rng.integers(0, 2)))
    elif style == "max":
        acc, pick = np.full(F, 6.0), (lambda j, v: 1.0)
    elif style == "min":
        acc, pick = np.full(F, -6.0), (lambda j, v: 0.0)
    else:  # brake, then speed up: the speed crosses the fast bound and the clip's ends
        k = int(rng.integers(0, F))
        acc = np.where(np.arange(F) < k, -6.0, 6.0)
        pick = lambda j, v: 0.0 if v >= 0 else 1.0  # noqa: E731  the slowest course while moving forward
    env = predict_envelope(np.array([x0]), np.array([v0]), F, LIM, COURSE)
    xs, vs = simulate(x0, v0, acc, pick)
    assert inside(env, xs, vs)


def test_bound_is_attained_by_the_extreme_driver():
    # full throttle on course 0 reaches x_hi; full braking on the slowest course reaches x_lo
    F = 30
    env = predict_envelope(np.array([100.0]), np.array([25.0]), F, LIM, COURSE)
    xs, vs = simulate(100.0, 25.0, np.full(F, 6.0), lambda j, v: 1.0)
    np.testing.assert_allclose(env.x_hi[0], xs, atol=F * 2e-7)
    np.testing.assert_allclose(env.v_hi[0], vs, atol=1e-10)
    xs, vs = simulate(100.0, 25.0, np.full(F, -6.0), lambda j, v: 0.0)
    np.testing.assert_allclose(env.x_lo[0], xs, atol=F * 2e-7)
    np.testing.assert_allclose(env.v_lo[0], vs, atol=1e-10)


def test_clip_pieces_above_the_speed_range():
    # a car above speed_max may only slow down towards it: the image is taken on both pieces
    env = predict_envelope(np.array([0.0, 0.0]), np.array([41.0, 39.9]), 10, LIM, CourseBound(0.0, 1.0, 1.0))
    xs, vs = simulate(0.0, 41.0, np.full(10, 6.0), lambda j, v: 1.0)
    assert inside(env, xs, vs, 0) and vs[-1] < 41.0
    assert env.v_hi[1, 1] == pytest.approx(39.9 + 0.4, abs=1e-9)  # below the range: the full 6 m/s²
    # an interval across speed_max: a car exactly at 40 m/s may still gain 0.4 m/s in a frame, more
    # than the fastest car of the interval (40.3 m/s) can keep
    xs, vs = simulate(0.0, 39.9, [1.5, 6.0], lambda j, v: 1.0)
    assert vs[-1] == pytest.approx(40.4) and inside(
        predict_envelope(np.array([0.0]), np.array([39.9]), 2, LIM, COURSE), xs, vs
    )


@settings(max_examples=150, deadline=None)
@given(v0=st.floats(0.0, 40.0), seed=st.integers(0, 2**31), k=st.integers(1, 29))
def test_refresh_from_inside_is_a_subset_without_the_intersection(v0, seed, k):
    """The monotonicity the refresh's soundness rests on: predicted again from any state the limits
    allow at frame k, the envelope lies in the old one (to rounding), before any intersection."""
    rng = np.random.default_rng(seed)
    F = 30
    old = predict_envelope(np.array([50.0]), np.array([v0]), F, LIM, COURSE)
    xs, vs = simulate(50.0, v0, rng.uniform(-6, 6, F), lambda j, v: rng.uniform())
    fresh = predict_envelope(np.array([xs[k]]), np.array([vs[k]]), F - k, LIM, COURSE, frame0=k)
    tol = 1e-9
    assert np.all(fresh.x_lo[0] >= old.x_lo[0, k:] - tol) and np.all(fresh.x_hi[0] <= old.x_hi[0, k:] + tol)
    assert np.all(fresh.v_lo[0] >= old.v_lo[0, k:] - tol) and np.all(fresh.v_hi[0] <= old.v_hi[0, k:] + tol)
    new, breach = refresh_envelope(old, np.array([xs[k]]), np.array([vs[k]]), k, LIM, COURSE)
    assert not breach[0]
    assert np.all(new.x_lo[0] >= old.x_lo[0, k:]) and np.all(new.x_hi[0] <= old.x_hi[0, k:])  # exact
    assert np.all(new.v_lo[0] >= old.v_lo[0, k:]) and np.all(new.v_hi[0] <= old.v_hi[0, k:])


def test_refresh_from_the_boundary_stays_inside_exactly():
    """An observation riding the old envelope's edge (inside: no breach) predicts a fresh envelope
    that pokes out by its margins; the intersection keeps the refreshed one inside to the bit."""
    old = predict_envelope(np.array([0.0]), np.array([25.0]), 30, LIM, COURSE)
    for k in (1, 7, 29):
        for x, v in ((old.x_hi[:, k], old.v_hi[:, k]), (old.x_lo[:, k], old.v_lo[:, k])):
            new, breach = refresh_envelope(old, x, v, k, LIM, COURSE)
            assert not breach[0]
            for name, sign in (("x_lo", 1), ("x_hi", -1), ("v_lo", 1), ("v_hi", -1)):
                assert np.all(sign * (getattr(new, name)[0] - getattr(old, name)[0, k:]) >= 0), (k, name)


def test_refresh_reports_an_observation_outside_and_restarts_it():
    old = predict_envelope(np.array([0.0, 0.0]), np.array([20.0, 20.0]), 30, LIM, COURSE)
    k = 15  # 1 s: car 0 where the limits allow, car 1 pushed 1 m past the fastest it can be
    x = np.array([20.0, old.x_hi[1, k] + 1.0])
    new, breach = refresh_envelope(old, x, np.array([20.0, 20.0]), k, LIM, COURSE, n_frames=30)
    assert breach.tolist() == [False, True]
    assert new.x_lo[1, 0] <= x[1] <= new.x_hi[1, 0] and new.frame0 == k and new.n_frames == 30
    with pytest.raises(IndexError, match="outside this envelope"):
        old.contains(x, x, 31)


def test_crashed_cars_brake_with_their_speed_on_a_fixed_course():
    c = np.cos(0.2)
    env = predict_envelope(
        np.array([0.0]), np.array([25.0]), 15, LIM, COURSE, crashed=np.array([True]), course_cos=np.array([c])
    )
    x, v = 0.0, 25.0
    for j in range(15):
        x, v = x + v * c * LIM.dt, v - v * LIM.dt  # highway-env: acceleration -speed, steering 0
        assert env.x_lo[0, j + 1] <= x <= env.x_hi[0, j + 1] and env.v_lo[0, j + 1] <= v <= env.v_hi[0, j + 1]
    assert env.v_hi[0, -1] - env.v_lo[0, -1] < 1e-9  # exact up to margins: a 6 m/s² bound would not do
    with pytest.raises(ValueError, match="course_cos"):
        predict_envelope(np.array([0.0]), np.array([25.0]), 5, LIM, COURSE, crashed=np.array([True]))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(dt=0.0, acc_max=6.0, speed_min=-40.0, speed_max=40.0), "dt"),
        (dict(dt=0.1, acc_max=-1.0, speed_min=-40.0, speed_max=40.0), "acc_max"),
        (dict(dt=0.1, acc_max=6.0, speed_min=1.0, speed_max=0.0), "speed_min"),
        (dict(dt=0.1, acc_max=float("nan"), speed_min=-40.0, speed_max=40.0), "finite"),
    ],
)
def test_bad_limits_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FrameLimits(**kwargs)


def test_bad_course_and_observations_are_refused():
    with pytest.raises(ValueError, match="cos_slow <= cos_fast"):
        CourseBound(20.0, 0.5, 0.7)
    with pytest.raises(ValueError, match="finite"):
        predict_envelope(np.array([np.nan]), np.array([1.0]), 3, LIM, COURSE)


def test_the_in_range_shortcut_is_the_clip_formula_to_the_bit():
    """``_speed_image`` skips the clip's pieces when every speed is inside the range: the same floats."""
    from rsca_gym.envelopes import _speed_image

    rng = np.random.default_rng(5)
    lo = rng.uniform(-40.0, 40.0, 1000)
    hi = np.minimum(lo + rng.uniform(0.0, 5.0, 1000), 40.0)
    n_lo, n_hi = _speed_image(lo, hi, LIM)
    a, dt = LIM.acc_max, LIM.dt

    def up(v):
        return np.where(
            v > 40.0, v + (40.0 - v) * dt, np.where(v < -40.0, v + np.maximum(a, -40.0 - v) * dt, v + a * dt)
        )

    def down(v):
        return np.where(
            v < -40.0, v + (-40.0 - v) * dt, np.where(v > 40.0, v + np.minimum(-a, 40.0 - v) * dt, v - a * dt)
        )

    assert np.array_equal(n_hi, np.maximum(up(hi), up(np.minimum(hi, 40.0))))
    assert np.array_equal(n_lo, np.minimum(down(lo), down(np.maximum(lo, -40.0))))


def test_speed_floor_a_car_that_reverses_is_a_breach():
    """With the no-reversing floor, braking to a stop stays inside, the lower speed bound never
    goes below 0 (less the margins), a car seen reversing is a breach, and one observed reversing
    gets the limits' envelope (non-empty, as without the floor)."""
    x, v = simulate(0.0, 3.0, np.full(60, -6.0), lambda j, v: 0.0)  # reverses after 0.5 s
    env = predict_envelope([0.0], [3.0], 60, LIM, COURSE, speed_floor=0.0)
    assert env.v_lo.min() >= -60 * 1e-12 - 1e-12
    stop = int(np.argmax(v < 0))
    assert inside_upto(env, x, v, stop)
    _, breach = refresh_envelope(env, [x[stop]], [v[stop]], stop, LIM, COURSE, speed_floor=0.0)
    assert breach.all()
    rev = predict_envelope([0.0], [-2.0], 30, LIM, COURSE, speed_floor=0.0)
    plain = predict_envelope([0.0], [-2.0], 30, LIM, COURSE)
    assert np.array_equal(rev.v_lo, plain.v_lo) and np.all(rev.v_lo <= rev.v_hi)


def inside_upto(env, xs, vs, n):
    return (
        np.all(env.x_lo[0, :n] <= xs[:n])
        and np.all(xs[:n] <= env.x_hi[0, :n])
        and np.all(env.v_lo[0, :n] <= vs[:n])
        and np.all(vs[:n] <= env.v_hi[0, :n])
    )
