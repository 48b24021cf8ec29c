"""highway-v0's own IDM/MOBIL traffic (50 cars, highway-env's defaults) against the longitudinal
envelopes of ``adapters/highway/idm_envelope.py``: on every simulation frame every car lies inside
its envelope, refreshed at every policy instant, unless it crashed; the premises of the proof
(heading and course bounds) hold on highway-env's own frames; other controllers are refused."""

from __future__ import annotations

import math

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0)
import numpy as np
import pytest

from rsca_gym.adapters.highway.idm_envelope import (
    IDMPremiseError,
    IDMTraffic,
    along_half_extent,
    audit_envelopes,
    idm_course_bound,
    idm_envelopes,
    idm_frame_limits,
)

H = 30  # frames ahead (2 s at highway-env's 15 Hz)


def run(seed: int, steps: int, hz: int = 5):
    env = gym.make("highway-v0", config={"policy_frequency": hz, "duration": steps // hz})
    env.reset(seed=seed)
    try:
        return audit_envelopes(env, steps, H)  # the ego idle in its lane among highway-v0's 50 cars
    finally:
        env.close()


@pytest.mark.parametrize("seed", [3, 11])
def test_highway_v0_traffic_never_leaves_its_envelopes(seed):
    r = run(seed, steps=60)
    assert r.frames >= 30 and r.car_frames >= 30 * 50
    assert r.outside == r.outside_crashed, r  # only cars that crashed into each other leave
    assert r.refresh_breaches == 0, r
    assert r.heading == 0 and r.course == 0, r  # the proof's premises on highway-env's frames
    assert r.acc_max <= 6.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(20))
def test_highway_v0_traffic_never_leaves_its_envelopes_long(seed):
    r = run(100 + seed, steps=200)
    assert r.outside == r.outside_crashed and r.refresh_breaches == 0, r
    assert r.heading == 0 and r.course == 0, r


def test_other_controllers_and_roads_are_refused():
    from highway_env.vehicle.behavior import AggressiveVehicle, LinearVehicle

    env = gym.make("highway-v0", config={"vehicles_count": 3})
    env.reset(seed=0)
    road, ego = env.unwrapped.road, env.unwrapped.vehicle
    for cls in (LinearVehicle, AggressiveVehicle):
        car = cls.create_from(next(v for v in road.vehicles if v is not ego))
        with pytest.raises(IDMPremiseError, match=cls.__name__):
            idm_frame_limits([car], 1 / 15)
    with pytest.raises(IDMPremiseError, match="IDMVehicle"):
        idm_frame_limits([ego], 1 / 15)  # the ego is not an IDM car
    car = next(v for v in road.vehicles if v is not ego)
    car.ACC_MAX = 8.0  # an instance overriding its class, which highway-env's act would read
    assert idm_frame_limits([car], 1 / 15).acc_max == 8.0
    with pytest.raises(IDMPremiseError, match="KP_HEADING"):
        idm_frame_limits([v for v in road.vehicles if v is not ego], 0.5)  # frames too long for the heading claim
    env.close()
    env = gym.make("racetrack-v0")
    env.reset(seed=0)
    others = [v for v in env.unwrapped.road.vehicles if v is not env.unwrapped.vehicle]
    with pytest.raises(IDMPremiseError, match="straight lanes"):
        idm_frame_limits(others, 1 / 15)
    env.close()


def test_along_half_extent():
    assert along_half_extent(5.0, 2.0, 0.0) == 2.5
    assert along_half_extent(5.0, 2.0, math.pi / 4) == pytest.approx(0.5 * math.hypot(5.0, 2.0))
    h = np.linspace(-0.3, 0.3, 601)
    assert np.max(2.5 * np.abs(np.cos(h)) + 1.0 * np.abs(np.sin(h))) <= along_half_extent(5.0, 2.0, 0.3) + 1e-15


def test_cars_steered_to_the_bounds_stay_inside():
    """The attacker's states: IDM cars sent to a lane three lanes away (their heading reference is
    clipped at pi/4 and held there), at speeds around the fast bound, slow and reversing, from
    headings at and past pi/4; highway-env's own frames. The premises hold on every frame, the
    envelopes contain every frame, and the fast course bound is nearly attained (a tighter one
    would be false), and so is the slow one, pi/4 + the largest slip, at a crawl."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = gym.make("highway-v0", config={"vehicles_count": 0, "lanes_count": 4})
    env.reset(seed=0)
    road = env.unwrapped.road
    road.vehicles = []  # the ego is not needed: only IDM cars, far apart
    cars = []
    for i, (speed, heading) in enumerate(
        [
            (19.7, 0.0),
            (19.7, -math.pi / 4),
            (25.0, 0.7),
            (30.0, math.pi / 4),
            (12.0, 0.0),
            (3.0, 0.3),
            (-3.0, 0.2),
            (1.0, 1.0),
            (0.02, 0.78),
        ]
    ):
        lane = road.network.get_lane(("0", "1", 0))
        car = IDMVehicle(road, lane.position(100.0 + 150.0 * i, 0.0), heading=heading, speed=speed)
        car.target_lane_index = ("0", "1", 3)  # 12 m to the side: the reference is clipped at pi/4
        car.enable_lane_change = False
        road.vehicles.append(car)
        cars.append(car)
    dt = 1.0 / env.unwrapped.config["simulation_frequency"]
    course, heading_bound = idm_course_bound(cars)
    envelope = idm_envelopes(cars, 45, dt)
    fast_course = slow_course = 0.0
    for f in range(45):
        road.act()
        heading = np.array([c.heading for c in cars])
        beta = np.array([math.atan(0.5 * math.tan(float(c.action["steering"]))) for c in cars])
        assert np.all(np.abs(heading) <= heading_bound)
        assert np.all(np.cos(heading + beta) >= course.lower(envelope.v_lo[:, f]))
        fast = envelope.v_lo[:, f] >= course.fast_speed
        fast_course = max(fast_course, float(np.max(np.abs(heading + beta)[fast], initial=0.0)))
        slow_course = max(
            slow_course, float(np.max(np.abs(heading + beta)[~fast & (heading_bound < 0.79)], initial=0.0))
        )
        road.step(dt)
        x = np.array([c.position[0] for c in cars])
        assert np.all(envelope.contains(x, np.array([c.speed for c in cars]), f + 1)), f
        assert not any(c.crashed for c in cars)
    assert fast_course > 0.97 * math.pi / 4  # the bound pi/4 is nearly reached on the fast frames
    beta_max = math.atan(math.tan(IDMVehicle.MAX_STEERING_ANGLE) / 2)
    assert slow_course > 0.97 * (math.pi / 4 + beta_max)  # and pi/4 + the largest slip on a slow one
    env.close()


def test_the_tracker_refuses_what_it_has_no_envelope_for():
    env = gym.make("highway-v0", config={"vehicles_count": 5, "policy_frequency": 5})
    env.reset(seed=1)
    traffic = IDMTraffic(30)
    with pytest.raises(RuntimeError, match="reset"):
        traffic.refresh(env)
    first = traffic.reset(env)
    assert first.frame0 == 0 and first.x_lo.shape == (5, 31)
    env.step(1)
    envelope, breach = traffic.refresh(env)
    assert envelope.frame0 == 3 and not breach.any()  # highway-env's frame counter: 3 frames a step at 5 Hz
    car = next(v for v in env.unwrapped.road.vehicles if v is not env.unwrapped.vehicle)
    car.KP_HEADING = 30.0  # edited behind the tracker's back: the heading claim no longer holds
    with pytest.raises(IDMPremiseError, match="KP_HEADING"):
        traffic.refresh(env)
    car.KP_HEADING = type(car).KP_HEADING
    env.unwrapped.road.vehicles.pop()  # a car gone between two instants
    with pytest.raises(IDMPremiseError, match="changed"):
        traffic.refresh(env)
    with pytest.raises(ValueError, match="n_frames"):
        IDMTraffic(0)
    env.close()
