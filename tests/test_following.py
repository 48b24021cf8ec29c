"""Fail-safe following on highway-v0 (adapters/highway/following.py): against highway-env's own IDM
cars, the shielded ego never comes within the collision test's reach of a leader while it moves,
and the same driver unshielded crashes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

highway_env = pytest.importorskip("highway_env")

from rsca_gym.adapters.highway.following import FollowingShield  # noqa: E402
from rsca_gym.failsafe import STANDSTILL  # noqa: E402


def _highway(**config) -> gym.Env:
    """highway-v0 with ``ContinuousAction`` and ``config`` over its defaults."""
    return gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}, **config})


def _duel(seed: int, hz: int, gap: float, v_lead: float):
    """highway-v0 on one lane with one IDM leader ``gap`` m ahead whose target speed an attacker
    flips between 0 and 40 m/s at random: IDM then brakes and accelerates at up to its clip."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = _highway(lanes_count=1, vehicles_count=0, policy_frequency=hz, duration=1000)
    env.reset(seed=seed)
    u = env.unwrapped
    ego = u.vehicle
    lane = u.road.network.get_lane(ego.lane_index)
    car = IDMVehicle(
        u.road, lane.position(float(ego.position[0]) + gap, 0.0), 0.0, v_lead, target_lane_index=ego.lane_index
    )
    car.enable_lane_change = False
    u.road.vehicles.append(car)
    return env, car


@pytest.mark.parametrize("hz", [15, 5])
def test_full_throttle_behind_an_adversarial_idm_leader(hz):
    rng = np.random.default_rng(hz)
    least, crashed_unshielded = np.inf, 0
    for seed in range(2):
        while True:  # a start from which braking is clear (the guarantee's premise)
            gap, v_lead = float(rng.uniform(40, 90)), float(rng.uniform(15, 30))
            env, car = _duel(seed, hz, gap, v_lead)
            if FollowingShield().reset(env).clear:
                break
        for shielded in (True, False):
            env, car = _duel(seed, hz, gap, v_lead)
            ego = env.unwrapped.vehicle
            flips = np.random.default_rng(seed)
            shield = FollowingShield()
            shield.reset(env)
            for _ in range(150 * hz // 15):
                car.target_speed = float(flips.choice([0.0, 40.0]))
                r = shield.certify(env, [1.0, 0.0])
                if shielded:
                    assert r.clear and not r.breaches and not r.ego_breach, r
                action = r.action if shielded else (1.0, 0.0)
                env.step(np.array(action))
                collisions = shield.account(env)
                if shielded:
                    assert not ego.crashed, collisions
                    if hz == 15 and abs(ego.speed) > STANDSTILL:  # every frame is an instant at 15 Hz
                        reach = 0.5 * (ego.diagonal + car.diagonal) + max(abs(ego.speed), abs(car.speed)) / 15
                        least = min(least, float(np.linalg.norm(car.position - ego.position)) - reach)
                elif ego.crashed:
                    crashed_unshielded += 1
                    assert [c.ego_at_fault for c in collisions] == [True]
                    break
            env.close()
    assert crashed_unshielded >= 2  # the same driver without the shield drives into the leader
    if hz == 15:
        # near highway-env's test: the envelope's worst case (below 19.63 m/s a leader may in
        # principle move at 86 degrees to the road, so its progress is nearly 0) is not what IDM
        # does, so the real gap keeps ~10 m; tests/test_failsafe.py rides the bound itself
        assert 0 < least < 15.0


def test_highway_v0_traffic_no_collision_at_fault():
    """highway-v0's own traffic (20 IDM/MOBIL cars, 5 Hz), full throttle in the ego's lane."""
    env = _highway(policy_frequency=5, vehicles_count=20)
    at_fault, steps = 0, 0
    for seed in range(2):
        env.reset(seed=seed)
        shield = FollowingShield()
        shield.reset(env)
        for _ in range(60):
            r = shield.certify(env, [1.0, 0.0])
            _, _, term, trunc, _ = env.step(np.array(r.action))
            at_fault += sum(c.ego_at_fault for c in shield.account(env))
            steps += 1
            if term or trunc:
                break
    env.close()
    assert at_fault == 0 and steps >= 100


def test_classification_of_a_rear_end_and_a_standstill():
    """A car that drives into the stopped or braking ego is at fault, not the ego."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = _highway(lanes_count=1, vehicles_count=0, duration=1000)
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    lane = u.road.network.get_lane(ego.lane_index)
    behind = IDMVehicle(u.road, lane.position(float(ego.position[0]) - 12.0, 0.0), 0.0, 30.0)
    behind.ACC_MAX, behind.COMFORT_ACC_MIN = 6.0, 0.0  # it does not brake in time
    behind.act = lambda action=None: behind.__setattr__("action", {"acceleration": 0.0, "steering": 0.0})
    u.road.vehicles.append(behind)
    shield = FollowingShield()
    with pytest.raises(Exception, match="act"):  # a car that is not highway-env's IDM is refused
        shield.reset(env)
    del behind.act  # back to IDMVehicle.act; it is simply too close and too fast to stop
    shield.reset(env)
    for _ in range(10):
        r = shield.certify(env, [-1.0, 0.0])
        env.step(np.array(r.action))
        collisions = shield.account(env)
        if collisions:
            assert all(not c.ego_at_fault and c.reason in ("rear", "standstill") for c in collisions)
            break
    else:
        pytest.fail("the car behind did not hit the ego")


@pytest.mark.parametrize("hz", [1, 15])
def test_full_lock_keeps_its_lane_shielded_and_leaves_it_unshielded(hz):
    """Full throttle with full lock, alternating sides, and random steering: shielded, the ego's
    footprint stays inside its lane strip on every frame (replayed exactly, every frame checked at
    15 Hz) and no collision is its fault; unshielded it leaves the lane within a few steps."""
    env = _highway(policy_frequency=hz, vehicles_count=10)
    rng = np.random.default_rng(hz)
    for shielded in (True, False):
        env.reset(seed=3)
        u = env.unwrapped
        shield = FollowingShield(lane_changes=False)
        shield.reset(env)
        y_lo, y_hi = shield.lane
        left = False
        for k in range(45 * hz if shielded else 10 * hz):
            want = [1.0, (1.0 if k % 4 < 2 else -1.0) if k < 20 * hz else float(rng.uniform(-1, 1))]
            r = shield.certify(env, want)
            _, _, term, trunc, _ = env.step(np.array(r.action if shielded else want))
            ego = u.vehicle
            ys = ego.polygon()[:, 1]
            inside = ys.min() >= y_lo and ys.max() <= y_hi
            if shielded:
                assert inside, (k, ys, shield.lane)
                assert not any(c.ego_at_fault for c in shield.account(env))
            elif not inside:
                left = True
                break
            if term or trunc:
                break
        if not shielded:
            assert left
    env.close()


def test_wrapper_reports_and_is_deterministic():
    """``FollowingWrapper``: ``info["shield"]`` carries the report and the collisions; the same seed
    and actions give the same trajectory; a NaN action gets the fail-safe's."""
    from rsca_gym.adapters.highway import FollowingWrapper

    def run():
        env = FollowingWrapper(_highway(policy_frequency=5, vehicles_count=8))
        obs, info = env.reset(seed=4)
        keys = {"action", "requested", "clipped", "clear", "leaders", "unsafe_cut_ins", "breaches", "least_gap"}
        assert keys | {"ego_breach", "lanes", "collisions", "passive"} == set(info["shield"])
        rng = np.random.default_rng(0)
        trace = []
        for k in range(15):
            act = np.array([np.nan, 0.0]) if k == 3 else rng.uniform(-1, 1, 2)
            expected = env.shield.failsafe_action(env.shield._state(env.env))
            obs, r, term, trunc, info = env.step(act)
            if k == 3:
                assert info["shield"]["action"] == expected and info["shield"]["clipped"]
            assert not info["shield"]["ego_breach"]
            trace.append(np.concatenate([env.unwrapped.vehicle.position, [env.unwrapped.vehicle.speed]]))
        env.close()
        return np.array(trace)

    assert np.array_equal(run(), run())


def test_leaders_are_the_cars_overlapping_the_lane_ahead():
    """A car straddling the lane's edge ahead is a leader; one beside, behind or in the next lane is not."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = _highway(lanes_count=3, vehicles_count=0, initial_lane_id=1)
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    x, y = float(ego.position[0]), float(ego.position[1])
    spots = {"straddling": (40.0, 2.9), "ahead": (60.0, 0.0), "next lane": (30.0, 4.0), "behind": (-30.0, 0.0)}
    for dx, dy in spots.values():
        u.road.vehicles.append(IDMVehicle(u.road, [x + dx, y + dy], 0.0, 20.0))
    shield = FollowingShield()
    shield.reset(env)
    assert shield.lane == (y - 2.0, y + 2.0)
    assert shield.leaders(env) == [
        0,
        1,
    ]  # the straddling car (its footprint reaches 2.9 - 1 = 1.9 < 2) and the one ahead


def test_refuses_an_ego_it_cannot_replay():
    """The dynamical bicycle (``ContinuousAction(dynamical=True)``) does not move as the replay does."""
    from rsca_gym.adapters.highway.idm_envelope import IDMPremiseError

    env = gym.make(
        "highway-v0", config={"action": {"type": "ContinuousAction", "dynamical": True}, "vehicles_count": 0}
    )
    env.reset(seed=0)
    with pytest.raises(IDMPremiseError, match="step"):
        FollowingShield().reset(env)


def test_passive_wrapper_sends_the_agents_actions_and_still_accounts():
    from rsca_gym.adapters.highway import FollowingWrapper

    env = FollowingWrapper(
        _highway(policy_frequency=5, vehicles_count=5),
        passive=True,
    )
    env.reset(seed=1)
    for _ in range(10):
        act = np.array([1.0, 0.3])
        before = env.unwrapped.vehicle.heading
        _, _, term, trunc, info = env.step(act)
        assert not info["shield"]["ego_breach"] and info["shield"]["passive"]
        assert (
            info["shield"]["clipped"] and env.unwrapped.vehicle.heading != before
        )  # the agent's steering, not the shield's
        if term or trunc:
            break


@pytest.mark.parametrize("hz,lane_changes", [(1, False), (5, False), (1, True), (5, True)])
def test_every_frame_stays_in_the_lane_against_an_edge_seeker(hz, lane_changes):
    """Every simulation frame (recorded inside highway-env's road step, not only the policy
    instants): a driver steering full lock towards the nearer edge (of the lane, or of the road
    with lane changes) at full throttle, then away from it, and every third step a NaN action that
    makes the shield send its fail-safe (the turning manoeuvre); the first seed without the step
    away."""
    env = _highway(policy_frequency=hz, vehicles_count=3)
    u = env.unwrapped
    worst = np.inf
    for seed in range(3):
        env.reset(seed=seed)
        shield = FollowingShield(lane_changes=lane_changes)
        shield.reset(env)
        y_lo, y_hi = (shield._lanes[0, 0], shield._lanes[-1, 1]) if lane_changes else shield.lane
        frames: list[np.ndarray] = []
        step = u.road.step

        def recorded(dt, step=step, frames=frames):
            step(dt)
            frames.append(u.vehicle.polygon()[:, 1].copy())

        u.road.step = recorded
        for k in range(25 * hz):
            y = float(u.vehicle.position[1])
            towards = 1.0 if y > 0.5 * (y_lo + y_hi) else -1.0
            # towards the edge, then away from it (the lateral motion turns inside the step: its
            # extreme is between two instants), then the fail-safe
            want = [[1.0, towards], [1.0, -towards], [np.nan, 0.0]][k % 3 if seed else min(k % 3, 2) * (k % 3 != 1)]
            r = shield.certify(env, want)
            _, _, term, trunc, _ = env.step(np.array(r.action))
            if term or trunc:
                break
        for ys in frames:
            worst = min(worst, ys.min() - y_lo, y_hi - ys.max())
    env.close()
    assert worst >= 0, worst  # inside the lane on every frame
    assert worst < 0.05  # and the driver pressed the footprint against the lane's edge


def test_a_step_whose_middle_leaves_the_lane_is_refused():
    """Heading towards the lane's edge and steering away at full lock, 1 s held: the footprint
    passes the edge inside the step and is back in the lane at its end. Such a step is refused
    (every frame is checked, not only where the step ends)."""
    from rsca_gym.failsafe import bicycle_frames

    env = _highway(policy_frequency=1, vehicles_count=0)
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    shield = FollowingShield()
    shield.reset(env)
    y_lo, y_hi = shield.lane
    L, W = ego.LENGTH, ego.WIDTH
    found = 0
    for h in np.linspace(0.02, 0.3, 15):
        for speed in (5.0, 10.0, 20.0):
            for room in np.linspace(0.0, 1.0, 21):  # the footprint's distance to the edge at the start
                y = y_hi - (0.5 * L * np.sin(h) + 0.5 * W * np.cos(h)) - room
                for d in (-np.pi / 4, -0.3, -0.1):
                    fr = bicycle_frames(float(ego.position[0]), y, h, speed, 0.0, d, shield.frames, L)
                    top = fr[:, 1] + 0.5 * L * np.abs(np.sin(fr[:, 2])) + 0.5 * W * np.abs(np.cos(fr[:, 2]))
                    if top[1:].max() > y_hi + 1e-6 and top[-1] < y_hi - 0.01:
                        ego.position[1], ego.heading, ego.speed = y, h, speed
                        c = shield.check(env, 0.0, [], d)
                        assert not c.ok and c.reason == "lane", (h, speed, room, d, c)
                        found += 1
    assert found >= 3  # the attack exists at highway-v0's 1 Hz


def test_a_car_cutting_in_too_close_is_reported_and_braked_for():
    """A car in the next lane, a few metres ahead, is sent into the ego's lane (MOBIL's lane change
    forced): it becomes a leader braking cannot clear, is reported as an unsafe cut-in, the
    fail-safe's braking is sent, and a collision with it is the other car's fault."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = _highway(lanes_count=2, vehicles_count=0, initial_lane_id=0, policy_frequency=5)
    env.reset(seed=0)
    u = env.unwrapped
    ego = u.vehicle
    other = u.road.network.get_lane(("0", "1", 1))
    car = IDMVehicle(
        u.road, other.position(float(ego.position[0]) + 12.0, 0.0), 0.0, 25.0, target_lane_index=("0", "1", 1)
    )
    car.enable_lane_change = False
    u.road.vehicles.append(car)
    shield = FollowingShield()
    assert shield.reset(env).leaders == ()
    car.target_lane_index = ego.lane_index  # the cut-in
    reported = False
    for _ in range(30):
        r = shield.certify(env, [1.0, 0.0])
        if r.unsafe_cut_ins:
            reported = True
            assert r.unsafe_cut_ins == (0,) and not r.clear
            assert r.action == shield.failsafe_action(shield._state(env))  # braking, not the agent's throttle
        env.step(np.array(r.action))
        for c in shield.account(env):
            assert not c.ego_at_fault and c.reason in ("unsafe_cut_in", "rear", "side")
        if ego.crashed:
            break
    assert reported


def _two_lanes_with(dx: float, v_car: float, v_ego: float = 25.0, lane: int = 1, seed: int = 0, y_ego: float = 0.0):
    """highway-v0 on 2 lanes, the ego in lane 0 at ``v_ego`` (its centre at ``y_ego``), one IDM car
    (no lane changes) in ``lane`` ``dx`` m ahead of the ego (behind if negative) at ``v_car`` (m/s)."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = _highway(lanes_count=2, vehicles_count=0, initial_lane_id=0, policy_frequency=5, duration=1000)
    env.reset(seed=seed)
    u = env.unwrapped
    ego = u.vehicle
    ego.speed = v_ego
    ego.position[1] = y_ego
    other = u.road.network.get_lane(("0", "1", lane))
    car = IDMVehicle(
        u.road, other.position(float(ego.position[0]) + dx, 0.0), 0.0, v_car, target_lane_index=("0", "1", lane)
    )
    car.enable_lane_change = False
    car.target_speed = v_car
    u.road.vehicles.append(car)
    return env, car


def _to_lane_1(env, acceleration: float = 0.0) -> list[float]:
    """The acceleration entry ``acceleration`` (none by default), steering at lane 1's centre line
    (y = 4 m; stable at 20-30 m/s)."""
    ego = env.unwrapped.vehicle
    steer = 0.03 * (4.0 - float(ego.position[1])) - 0.3 * float(ego.heading)
    return [acceleration, float(np.clip(steer / (np.pi / 4), -1.0, 1.0))]


def test_a_lane_change_on_an_empty_road_is_let_through():
    """Nothing in the way: the driver's steering is sent unchanged until the ego's centre is in lane
    1 (later it may be clipped near the road's edge), and the ego ends in lane 1, its footprint on
    the road on every step."""
    env = _highway(lanes_count=2, vehicles_count=0, initial_lane_id=0, policy_frequency=5)
    env.reset(seed=0)
    shield = FollowingShield()
    assert shield.reset(env).lanes == (0, 0)
    u, seen = env.unwrapped, set()
    for _ in range(50):
        r = shield.certify(env, _to_lane_1(env))
        assert r.clear and (u.vehicle.lane_index[2] == 1 or r.action[1] == r.requested[1])
        seen.add(r.lanes)
        env.step(np.array(r.action))
        ys = u.vehicle.polygon()[:, 1]
        assert ys.min() >= -2.0 and ys.max() <= 6.0
    assert u.vehicle.lane_index[2] == 1 and (0, 1) in seen and r.lanes == (1, 1)


@pytest.mark.parametrize("dx,v_car,a", [(-6.0, 30.0, 0.0), (-12.0, 32.0, 0.0), (-3.0, 25.0, -0.1)])
def test_no_lane_change_in_front_of_a_car_that_could_not_stop(dx, v_car, a):
    """A faster car close behind in the next lane (or one beside the ego at its speed, which the
    driver lets pass by easing off, ``a``): the driver's lane change into its path is refused
    while the car could not stop behind the ego's fail-safe on its duty (braking at 5 m/s²): the
    ego's certified lanes take that lane in only once the car is ahead or far enough behind, and
    nothing collides. Unshielded, the same driver cuts in front of it, and the accounting books
    the entry as unsafe (the ego is at fault if they touch)."""
    from rsca_gym.failsafe import follower_gap

    for shielded in (True, False):
        env, car = _two_lanes_with(dx, v_car)
        u = env.unwrapped
        shield = FollowingShield()
        shield.reset(env)
        entered, booked = None, set()
        for k in range(60):
            want = _to_lane_1(env, a)
            r = shield.certify(env, want)
            sent = r.action if shielded else want
            if not shielded:
                before = shield._books.strip
                shield.record_sent(sent)
                booked |= shield._books.cut
                if before[1] == 0 and shield._books.strip[1] == 1:  # the step that enters lane 1 is booked
                    assert shield._books.cut == {0}, k
            if shielded and r.lanes[1] == 1 and entered is None:
                entered = k
                ego = u.vehicle
                # the follower's duty holds at the entry, by an independent reckoning: the ego's
                # fail-safe and the car's braking both replayed from the instant of the entry
                if float(car.position[0]) <= float(ego.position[0]):
                    gap = float(ego.position[0]) - float(car.position[0])
                    need = v_car**2 / 10 - float(ego.speed) ** 2 / 10 + 0.5 * (ego.diagonal + car.diagonal)
                    assert gap > need - 3.0, (k, gap, need)  # (Euler frames shift the stops by ~ v dt)
            env.step(np.array(sent, dtype=np.float64))
            collisions = shield.account(env)
            if shielded:
                assert not u.vehicle.crashed, collisions
            elif collisions:
                assert all(c.ego_at_fault and c.reason == "unsafe_lane_change" for c in collisions), collisions
        if shielded:
            assert entered is not None and entered > 0  # it waited, then changed lanes
        else:
            assert booked == {0}  # the unshielded entry was booked as unsafe (while the car was behind)
        env.close()
    assert follower_gap  # (imported for the docstring's reckoning)


@pytest.mark.parametrize("dx,v_car", [(10.0, 15.0), (25.0, 10.0), (3.0, 25.0)])
def test_no_lane_change_into_a_slower_car_ahead_in_the_next_lane(dx, v_car):
    """A slower car just ahead in the next lane: entering its lane would leave no room to brake
    behind it, so the driver's lane change waits until the ego could stop behind it (or has passed
    it); every step sent is clear and nothing collides. Unshielded, the same driver hits it, at fault."""
    crashed = 0
    for shielded in (True, False):
        env, car = _two_lanes_with(dx, v_car)
        u = env.unwrapped
        shield = FollowingShield()
        shield.reset(env)
        for _ in range(60):
            want = _to_lane_1(env)
            r = shield.certify(env, want)
            sent = r.action if shielded else want
            if shielded:
                assert r.clear, r
            else:
                shield.record_sent(sent)
            env.step(np.array(sent, dtype=np.float64))
            collisions = shield.account(env)
            if shielded:
                assert not u.vehicle.crashed, collisions
            elif collisions:
                assert all(c.ego_at_fault for c in collisions), collisions
                crashed += 1
                break
        env.close()
    assert crashed == 1


@pytest.mark.parametrize("dx", [90.0, 120.0])
def test_a_car_committed_to_a_lane_change_into_the_egos_lane_leads_at_once(dx):
    """A slower car ahead in lane 1 turns to lane 0, the ego's (its ``target_lane_index`` set, as
    MOBIL does): from the first instant after, it is a leader of the ego's lane (its path is its
    footprint and where its target lane takes it), before its footprint enters, so the ego brakes
    for it in time: never an unsafe cut-in, no collision."""
    env, car = _two_lanes_with(dx, 20.0)
    u = env.unwrapped
    shield = FollowingShield(lane_changes=False)
    shield.reset(env)
    for k in range(60):
        if k == 3:
            car.target_lane_index = ("0", "1", 0)
        r = shield.certify(env, [1.0, 0.0])
        if k == 3:  # the footprint is still in lane 1; the path is not
            assert float(car.polygon()[:, 1].min()) > 2.0 and 0 in r.leaders, r
        assert not r.unsafe_cut_ins and r.clear, (k, r)
        env.step(np.array(r.action))
        assert not u.vehicle.crashed, shield.account(env)
    assert u.vehicle.lane_index[2] == 0 and car.lane_index[2] == 0
    env.close()


def _cannot_stop_behind(ego, car, a_entry: float, T: float = 1.0 / 5) -> bool:
    """An independent reckoning, 3 m to spare: ``car``, behind the ego, braking at 5 m/s² from now,
    would not stop behind the ego braking at 5 m/s² after a step of ``a_entry`` (5 m/s² per unit)."""
    v0, v1 = float(ego.speed), min(float(ego.speed) + 5.0 * a_entry * T, 40.0)
    ego_stop = float(ego.position[0]) + 0.5 * (v0 + v1) * T + v1**2 / 10
    car_stop = float(car.position[0]) + float(car.speed) ** 2 / 10
    return car.position[0] < ego.position[0] and car_stop > ego_stop - 0.5 * (ego.diagonal + car.diagonal) + 3.0


@pytest.mark.parametrize("dx,v_car", [(-25.0, 32.0), (-15.0, 30.0), (-40.0, 36.0)])
def test_no_moving_sideways_into_the_path_of_a_car_close_behind(dx, v_car):
    """The ego straddles lanes 0 and 1 (its footprint 0.2 m into lane 1: both are its lanes from
    reset), a faster car close behind in lane 1, and the driver steers into lane 1 at full
    throttle. Speeding up does not help a car that cannot stop: while it could not stop behind the
    ego on its duty (an independent reckoning, with 3 m to spare), the ego's footprint stays out of
    its path (below its footprint's lower edge); once it could, the ego changes lanes, and nothing
    collides. Unshielded, the same driver moves into its path while it is that close."""
    entered = {}
    for shielded in (True, False):
        env, car = _two_lanes_with(dx, v_car, v_ego=20.0, y_ego=1.2)
        u = env.unwrapped
        shield = FollowingShield()
        assert shield.reset(env).lanes == (0, 1)
        path_lo = float(car.polygon()[:, 1].min())
        for k in range(40):
            ego = u.vehicle
            steer = 0.03 * (4.0 - float(ego.position[1])) - 0.3 * float(ego.heading)
            want = [1.0, float(np.clip(steer / (np.pi / 4), -1.0, 1.0))]
            r = shield.certify(env, want)
            sent = r.action if shielded else want
            if not shielded:
                shield.record_sent(sent)
            close = _cannot_stop_behind(ego, car, sent[0])
            env.step(np.array(sent, dtype=np.float64))
            into = float(u.vehicle.polygon()[:, 1].max()) > path_lo
            if close and into:
                entered.setdefault(shielded, k)
            if shielded:
                assert not u.vehicle.crashed, shield.account(env)
        if shielded:
            assert u.vehicle.lane_index[2] == 1  # it changed lanes once it could
        env.close()
    assert True not in entered and False in entered, entered


@pytest.mark.parametrize("dx,v_car,per", [(-12.0, 30.0, 3), (-30.0, 38.0, 3), (-25.0, 36.0, 5)])
def test_no_slowing_down_along_the_road_in_front_of_a_car_close_behind(dx, v_car, per):
    """A faster car close behind in lane 1 turning into lane 0, the ego's: its path (lane 1 to
    lane 0) covers nearly the whole road, so the ego cannot get out of it, and full throttle with
    full lock switching sides (every ``per`` steps) would turn the ego across the road and cost it
    speed along the road. While the car could not stop on its duty (an independent reckoning, 3 m
    to spare) and the ego's footprint after a step overlaps the car's path, the ego ends the step
    at least as far along the road as the fail-safe's step would have taken it (highway-env's own
    step on a copy of the env): it never slows down faster than its last plan; nothing collides."""
    import copy

    env, car = _two_lanes_with(dx, v_car, v_ego=20.0)
    car.target_lane_index = ("0", "1", 0)
    u = env.unwrapped
    shield = FollowingShield()
    shield.reset(env)
    checked = 0
    for k in range(40):
        ego = u.vehicle
        ys = car.polygon()[:, 1]
        path = (
            min(float(ys.min()), float(ys.min()) - float(car.position[1])),
            max(float(ys.max()), float(ys.max()) - float(car.position[1])),
        )
        r = shield.certify(env, [1.0, 1.0 if (k // per) % 2 == 0 else -1.0])
        close = _cannot_stop_behind(ego, car, r.action[0])
        twin = copy.deepcopy(u)
        twin.step(np.array(shield.failsafe_action(FollowingShield._state(env)), dtype=np.float64))
        env.step(np.array(r.action, dtype=np.float64))
        e_ys = u.vehicle.polygon()[:, 1]
        if close and float(e_ys.max()) > path[0] and float(e_ys.min()) < path[1]:
            checked += 1
            assert float(u.vehicle.position[0]) >= float(twin.vehicle.position[0]) - 1e-6, k
        assert not u.vehicle.crashed, shield.account(env)
    assert checked >= 3
    env.close()


def test_no_steering_across_the_road_in_front_of_a_car_close_behind():
    """highway-v0's own traffic at 5 Hz, full throttle with full lock switching sides every 2 s
    (``scripts/following_drivers.py``'s ``lock``, seed 9): the episode where the drivers table found
    the rule against slowing down in front of a car close behind (the ego crossed the road at 76
    degrees and a car close behind ran into it, at step 194). Every step sent is clear, or the
    fail-safe's after a car cut in too close (reported); the episode now ends at step 24, where a
    car changing lanes (MOBIL) from lane 2 into lane 1 cuts in 9 m ahead of the ego at 12 m/s
    slower: unsafe, reported as it commits (its path), and its collision is not the ego's fault.
    No collision with a car behind, none at fault."""
    env = _highway(policy_frequency=5)
    env.reset(seed=9)
    shield = FollowingShield()
    shield.reset(env)
    cut_in: set[int] = set()
    for k in range(1, 201):
        r = shield.certify(env, [1.0, 1.0 if (k // 10) % 2 == 0 else -1.0])
        cut_in |= set(r.unsafe_cut_ins)  # not clear only while a car that cut in unsafely leads
        assert r.clear or cut_in & set(r.leaders) or k <= 3, (k, r)
        _, _, term, trunc, _ = env.step(np.array(r.action))
        collisions = shield.account(env)
        assert all(not c.ego_at_fault and c.reason not in ("rear", "side") for c in collisions), (k, collisions)
        assert all(c.other in cut_in for c in collisions), (k, collisions, cut_in)
        if term or trunc:
            break
    env.close()


@pytest.mark.parametrize("reaction", [0.0, 0.6])
def test_the_duty_checks_early_exit_agrees_with_the_full_check(reaction):
    """``_duty_ok`` skips ``follower_gap`` for a car far enough behind, by a bound on how far its
    duty can reach. Against the full check on the plans a lane change is certified with, for cars
    placed all around that bound's edge at speeds from 0 to 40 m/s: the same answer every time
    (the shortcut never lets through a car the full check would refuse)."""
    from dataclasses import replace

    from rsca_gym.failsafe import CLEAR_MARGIN, follower_gap

    env, car = _two_lanes_with(-40.0, 30.0)
    shield = FollowingShield(follower_reaction=reaction)
    shield.reset(env)
    seen = []
    original = shield._duty_ok
    shield._duty_ok = lambda now, i, x_lo, vs, creep: (
        seen.append((now, x_lo, vs, creep)) or original(now, i, x_lo, vs, creep)
    )
    for _ in range(30):  # until a plan touches lane 1, where the car is
        env.step(np.array(shield.certify(env, _to_lane_1(env, 1.0)).action))
        if seen:
            break
    assert seen
    rng = np.random.default_rng(3)
    checked, outcomes = 0, set()
    for now, x_lo, vs, creep in seen[:: max(1, len(seen) // 6)]:
        for v in np.linspace(0.0, 40.0, 9):
            for back in np.concatenate([np.linspace(0.0, 400.0, 41), rng.uniform(0.0, 400.0, 20)]):
                probe = replace(now, x=np.array([float(now.state[0]) - back]), v=np.array([v]), half=now.half[:1])
                full = follower_gap(
                    x_lo, vs, creep, probe.x[0], v, shield._half_diag + probe.half[0],
                    shield.frames.dt, shield.follower_brake, shield._reaction, shield._a_up,
                ) > CLEAR_MARGIN  # fmt: skip
                assert original(probe, 0, x_lo, vs, creep) == full, (v, back)
                checked += 1
                outcomes.add(full)
    assert checked >= 500 and outcomes == {True, False}
    env.close()


def test_the_plans_lower_bound_on_x_holds_on_highway_envs_own_frames():
    """The plan's lower bound on the ego's x (``_ego_x_lo``: the replayed frames' own, then the
    straight rest's steps shrunk by 1e-12 and 1e-9 m off for the sums' rounding) against
    highway-env's own Vehicle stepping the same step and fail-safe frame by frame, from 300 random
    states (speeds 0-40 m/s, headings at and below ``HEADING_ZERO``, random accelerations and
    small steering): never above it, on any frame, by a single ulp."""
    import copy

    from rsca_gym.adapters.highway.following import ANYWHERE, HEADING_ZERO
    from rsca_gym.failsafe import CLEAR_MARGIN

    env = _highway(lanes_count=2, vehicles_count=0, policy_frequency=5, duration=1000)
    env.reset(seed=0)
    u = env.unwrapped
    shield = FollowingShield()
    shield.reset(env)
    rng = np.random.default_rng(11)
    F, dt = shield.frames.frames, shield.frames.dt
    rest_frames = 0
    for _ in range(300):
        ego = u.vehicle
        ego.position = np.array([rng.uniform(0.0, 5000.0), rng.uniform(-1.0, 5.0)])
        ego.heading = float(
            rng.choice([0.0, HEADING_ZERO, -HEADING_ZERO, 0.5 * HEADING_ZERO, rng.uniform(-0.05, 0.05)])
        )
        ego.speed = float(rng.choice([0.0, 40.0, rng.uniform(0.0, 40.0)]))
        now = shield._snapshot(env)
        a_entry, d_entry = float(rng.uniform(-1.0, 1.0)), float(rng.choice([0.0, rng.uniform(-0.02, 0.02)]))
        p = shield._evaluate(now, shield.applied(a_entry), shield._steer(d_entry), 2 * CLEAR_MARGIN, ANYWHERE)
        x_lo = p.course.x_lo
        car = copy.deepcopy(ego)
        xs, entries = [float(car.position[0])], (a_entry, d_entry)
        while len(xs) < len(x_lo):
            car.act({"acceleration": shield.applied(entries[0]), "steering": shield._steer(entries[1])})
            for _ in range(F):
                car.step(dt)
                xs.append(float(car.position[0]))
            state = np.array([float(car.position[0]), float(car.position[1]), float(car.heading), float(car.speed)])
            entries = shield.failsafe_action(state)
        xs = np.array(xs[: len(x_lo)])
        assert np.all(xs >= x_lo), (np.max(x_lo - xs), ego.speed, ego.heading)
        rest_frames += len(x_lo) - F
    assert rest_frames > 10_000
    env.close()
