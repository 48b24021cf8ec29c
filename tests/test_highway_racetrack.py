"""highway-env's racetrack-v1 (and -v0: the same road) under the shield (issue 14): geometry, refusals, drivers, traffic."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers racetrack-v1 and -v0)
import numpy as np
import pytest

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayRacetrackAdapter
from rsca_gym.design import DesignEnvelopeError

from .helpers import SilentAfter

FAST = {"policy_frequency": 15}  # one simulation frame per action (a fit is shipped for 5 Hz and 15 Hz)


class Driver:
    """Random, bang-bang or full-lock steering (one action of shape (1,))."""

    def __init__(self, kind: str, seed: int = 0) -> None:
        self.kind, self.rng = kind, np.random.default_rng(seed)

    def predict(self, obs, deterministic: bool = True):
        if self.kind == "random":
            a = self.rng.uniform(-1.0, 1.0, 1)
        elif self.kind == "bang-bang":
            a = self.rng.choice([-1.0, 1.0], 1)
        else:
            a = np.array([1.0 if self.kind == "full-lock-left" else -1.0])
        return a.astype(np.float32), None


DRIVERS = ("random", "full-lock-left", "full-lock-right", "bang-bang")


def _make(other_vehicles: int = 0, shielded: bool = True, **config):
    env = gym.make("racetrack-v1", config={"other_vehicles": other_vehicles, **FAST, **config})
    return SafetyWrapper(env, adapter=HighwayRacetrackAdapter()) if shielded else env


def _watch_frames(env, out: dict) -> None:
    """Count the ego's off-road *frames* (highway-env simulates several per action at 5 Hz; its
    crash flag is set on the frame a collision happens and stays set)."""
    veh = env.unwrapped.vehicle
    step = veh.step

    def each_frame(dt):
        step(dt)
        out["frames"] += 1
        out["off_road_frames"] += not veh.on_road

    veh.step = each_frame


def _run(env, driver, episodes: int, steps: int, seed: int = 0) -> dict:
    out = {"steps": 0, "off_road": 0, "crashed": 0, "breaches": 0, "bad_without_breach": 0, "failures": 0}
    out.update(max_residual_share=0.0, preview_breaches=0, frames=0, off_road_frames=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the monitor warns once per kind of breach
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            _watch_frames(env, out)
            breach_seen = False
            for _ in range(steps):
                frames_off = out["off_road_frames"]
                obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
                veh = env.unwrapped.vehicle
                bad = (not veh.on_road) or veh.crashed or out["off_road_frames"] > frames_off
                out["steps"] += 1
                out["off_road"] += not veh.on_road
                out["crashed"] += bool(veh.crashed)
                if "shield" in info:
                    sh = info["shield"]
                    breach_seen |= sh["assumption_breach"]
                    out["breaches"] += sh["assumption_breach"]
                    out["preview_breaches"] += sh["preview_breach"]
                    out["failures"] += sh["controller_failure"]
                    out["bad_without_breach"] += bad and not breach_seen
                    if not sh["assumption_breach"]:  # residuals inside D unless reported
                        share = np.abs(env.monitor.last_residual) / env.filter.design.D.ub
                        assert np.all(share <= 1.0 + 1e-6), share
                        out["max_residual_share"] = max(out["max_residual_share"], float(share.max()))
                if term or trunc:
                    break
    return out


def _corner_reach(tr, s: float, e: float, tilt: float, length: float, width: float) -> float:
    """The largest |s(corner) - s| (m) of a ``length`` x ``width`` rectangle centred ``e`` off the
    centre line at arc length ``s`` and tilted by ``tilt`` against it (corners by ``Track.project``)."""
    i = int(np.searchsorted(tr.s, s)) % tr.x.size
    h = float(tr.heading_at(tr.s[i]))
    cx, cy = tr.x[i] - e * math.sin(h), tr.y[i] + e * math.cos(h)
    worst = 0.0
    for a in (-0.5, 0.5):
        for b in (-0.5, 0.5):
            dx, dy = a * length, b * width
            c, sn = math.cos(h + tilt), math.sin(h + tilt)
            ps = tr.project(np.array([cx + c * dx - sn * dy, cy + sn * dx + c * dy]), float(tr.s[i]))[0]
            d = (ps - float(tr.s[i]) + tr.length / 2) % tr.length - tr.length / 2
            worst = max(worst, abs(d))
    return worst


def test_every_corner_of_every_footprint_lies_inside_its_declared_extent_along_s():
    """On every curve: each corner of another vehicle anywhere in its declared lane envelope at any
    tilt it may have, and of the ego anywhere in X at its largest tilt, projects within half the
    declared length of its centre's s (``along_extent``; unscaled lengths miss by up to 0.56 m)."""
    env = _make(other_vehicles=3)
    env.reset(seed=0)
    ad = env.adapter
    tr, veh = ad.track, type(env.unwrapped.vehicle)
    ego_len, ego_w = ad._ego_extent(env.env)
    t_ego = math.asin((ego_w - veh.WIDTH) / veh.LENGTH)
    cases = [(veh.LENGTH, veh.WIDTH, t_ego, -ad.edge_limit(env.env), ad.edge_limit(env.env), ego_len)]
    for v, ev in zip(ad._others(env.env), ad._envelopes, strict=True):
        t = ad.vehicle_heading_error
        reach = v.WIDTH / 2 + v.LENGTH / 2 * math.sin(t)  # its centre's room inside the envelope
        cases.append((v.LENGTH, v.WIDTH, t, ev.y_min + reach, ev.y_max - reach, ev.length))
    over = []
    curved = np.abs(tr.curvature(tr.s)) > 0.5 * tr.kappa_bound
    for length, width, t, e_lo, e_hi, declared in cases:
        worst = 0.0
        for s in tr.s[curved][::6]:
            for e in np.linspace(e_lo, e_hi, 5):
                for tilt in (-t, 0.0, t):
                    worst = max(worst, _corner_reach(tr, float(s), float(e), tilt, length, width))
        over.append((worst, declared / 2))
    assert all(w <= half for w, half in over), over
    # and the scaling is what makes it hold: an unscaled length would be exceeded on the curves
    assert any(w > math.hypot(case[0], case[1]) / 2 for (w, _), case in zip(over, cases, strict=True)), over


def test_the_slivers_at_junctions_where_highway_env_says_off_road_are_holes():
    """Next to a junction of two sections highway-env's closest lane can be the other lane and the
    point off it (a 5 Hz random run met one at a frame, 8 mm inside lane 0). On a grid offset from
    the adapter's (every 0.07 m along ±1.4 m of each junction, 0.013 m across ±0.19 m, four tilts),
    every point highway-env counts as off-road lies in a hole."""
    env = _make()
    env.reset(seed=0)
    ad = env.adapter
    tr, net = ad.track, env.unwrapped.road.network
    found = missed = 0
    frm, to = "a", "b"
    for _ in range(len(net.graph)):
        lane0 = net.graph[frm][to][0]
        s0 = tr.project(lane0.position(0.0, tr.lane_width / 2))[0]
        for s in s0 + np.arange(-1.4, 1.4, 0.07):
            i = int(np.searchsorted(tr.s, s % tr.length)) % tr.x.size
            h = float(tr.heading[i])
            for ey in np.arange(-0.19, 0.19, 0.013):
                p = np.array([tr.x[i] - ey * math.sin(h), tr.y[i] + ey * math.cos(h)])
                for dh in (-0.45, -0.2, 0.2, 0.45):
                    if net.get_lane(net.get_closest_lane_index(p, h + dh)).on_lane(p):
                        continue
                    found += 1
                    ps, pe, _ = tr.project(p)
                    missed += not any(a <= ps <= b and lo <= pe <= hi for a, b, lo, hi in tr.holes)
        frm, to = to, next(iter(net.graph[to]))
    assert found > 0 and missed == 0, (found, missed)


@pytest.mark.parametrize("env_id, kind", [("racetrack-v0", "random"), ("racetrack-v1", "full-lock-left")])
def test_the_default_configuration_in_one_line(env_id, kind):
    """racetrack-v0 and -v1 (the same lanes) exactly as gym.make gives them (5 Hz policy, three
    frames per action, one IDM car): shielded with the fit shipped for them, no frame off the road
    and no crash unless a breach was reported first, no Controller failure."""
    env = SafetyWrapper(gym.make(env_id), adapter=HighwayRacetrackAdapter())
    r = _run(env, Driver(kind, seed=7), episodes=1, steps=150)
    print("racetrack-v0 default:", r)
    assert r["frames"] == 3 * r["steps"] and r["steps"] == 150, r
    assert r["bad_without_breach"] == 0 and r["failures"] == 0, r
    assert r["preview_breaches"] == 0, r


def test_a_configuration_without_a_fit_is_refused_naming_the_ones_shipped():
    env = SafetyWrapper(gym.make("racetrack-v0", config={"policy_frequency": 3}), adapter=HighwayRacetrackAdapter())
    with pytest.raises(DesignEnvelopeError, match=r"no model fitted for .*'policy_frequency': 3.*fits are shipped for"):
        env.reset(seed=0)
    # another cap than the fit's is another configuration too
    env = SafetyWrapper(gym.make("racetrack-v0"), adapter=HighwayRacetrackAdapter(max_slip=0.2))
    with pytest.raises(DesignEnvelopeError, match=r"'max_slip': 0\.2"):
        env.reset(seed=0)


def test_the_frame_margins_hold_on_highway_envs_own_frames():
    """From random states and inputs across the shield's X x U at 5 Hz, highway-env's own frames
    (a private copy of the env, its vehicle stepped frame by frame): each frame's e_y and heading
    error lie within the interval of their values at the two policy instants widened by
    ``frame_margin`` and ``frame_tilt`` (the proofs in their docstrings)."""
    import copy

    env = gym.make("racetrack-v0", config={"other_vehicles": 0})
    env.reset(seed=0)
    ad = HighwayRacetrackAdapter()
    ad.bind(env)
    fm, ft = ad.frame_margin(env), ad.frame_tilt(env)
    X, U = ad.shield_boxes(env, frame_margin=False)
    tr = ad.track
    rng = np.random.default_rng(4)
    sim = copy.deepcopy(env.unwrapped)
    veh, dt = sim.vehicle, 1.0 / sim.config["simulation_frequency"]
    worst_y = worst_t = 0.0
    for _ in range(300):
        s0 = float(rng.uniform(0.0, tr.length))
        e0 = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 1.0) * X.ub[0])
        i = int(np.searchsorted(tr.s, s0)) % tr.x.size
        h = float(tr.heading_at(tr.s[i]))
        veh.position = np.array([tr.x[i] - e0 * math.sin(h), tr.y[i] + e0 * math.cos(h)])
        b_max = U.ub[0] + abs(ad._U_psi) * ad.psi_max(env)
        if rng.random() < 0.5:  # anywhere in X x U
            veh.heading = h + float(rng.uniform(-1.0, 1.0)) * (X.ub[1] + abs(ad._X_psi[1]) * ad.psi_max(env))
            beta = float(rng.uniform(-1.0, 1.0)) * b_max
        else:  # the worst: full slip, the path tangent to the road half way (its bulge beyond both ends)
            beta = float(rng.choice([-1.0, 1.0])) * b_max
            turn = veh.speed * math.sin(beta) / (veh.LENGTH / 2) / sim.config["simulation_frequency"]
            veh.heading = h - beta - turn * (ad.frames(env) - 1) / 2 + float(rng.normal(0.0, 0.01))  # course psi + beta
        veh.action = {"steering": math.atan(2.0 * math.tan(beta)), "acceleration": 0.0}
        F = ad.frames(env)
        ey, et = [], []  # frames 0..F: the policy instants are the first and the last
        for j in range(F + 1):
            _, lat, head = tr.project(veh.position, float(tr.s[i]))
            ey.append(lat)
            et.append((veh.heading - head + math.pi) % (2 * math.pi) - math.pi)
            if j < F:
                veh.step(dt)
        for vals, worst in ((ey, "y"), (et, "t")):
            lo, hi = min(vals[0], vals[F]), max(vals[0], vals[F])
            out = max(max(lo - v, v - hi) for v in vals)
            if worst == "y":
                worst_y = max(worst_y, out)
            else:
                worst_t = max(worst_t, out)
    print("frame excursions:", worst_y, fm, worst_t, ft)
    assert 0.0 < worst_y <= fm and worst_t <= ft, (worst_y, fm, worst_t, ft)


@pytest.mark.parametrize("kind", DRIVERS)
def test_drivers_stay_on_the_road_under_the_shield(kind):
    """At 15 Hz without traffic: no off-road step, crash or Controller failure, and no breach at
    all (the fitted model's D holds and Psi, 0.16 rad/s, covers the preview's largest 0.141)."""
    r = _run(_make(), Driver(kind, seed=3), episodes=1, steps=240)
    assert r["off_road"] == 0 and r["crashed"] == 0 and r["failures"] == 0, r
    assert r["breaches"] == 0 and r["off_road_frames"] == 0, r


def test_a_preview_outside_psi_is_reported_where_a_plan_relies_on_it():
    """``preview_outside_psi`` looks at the entries from the end of the Controller's horizon on."""
    from types import SimpleNamespace

    from rsca_gym.wrappers import preview_outside_psi

    design = SimpleNamespace(psi_bound=(-0.1, 0.1), horizon=5)
    psi = np.zeros((20, 1))
    psi[3] = 0.5  # inside the horizon of step 0: the stage constraints use it as it is
    sc = SimpleNamespace(psi=psi)
    assert not preview_outside_psi(sc, design, 0)
    psi[4] = -0.2  # step 0's plan ends at 4 = 0 + 5 - 1: its terminal law relies on this entry
    assert preview_outside_psi(sc, design, 0) and preview_outside_psi(
        [SimpleNamespace(psi=np.zeros((20, 1))), sc], design, 0
    )
    assert not preview_outside_psi(sc, design, 5)  # passed already
    psi[4], psi[9] = 0.0, 0.2  # above Psi, later in the tail
    assert preview_outside_psi(sc, design, 0) and preview_outside_psi(sc, design, 5)


def test_the_theorems_candidate_stays_valid_under_re_anchoring_on_every_controller_step():
    """The preview is re-anchored at the car every step, so the last plan obeys an older preview
    than the schedule bound now. The solver goes silent after the first detection, so the
    Theorem's candidate drives alone for the rest of the episode: on every Controller step with no
    breach reported so far it exists (its nominal states re-verified against the refreshed
    schedule) and the state lies in its tube (x_k - x̄_k in Z), and the car stays on the road.
    The step residual against that plan's preview is what the monitor checks (``Decision.nominal``):
    where the tube could fail, a breach is reported first (at 5 Hz the bang-bang run's candidate,
    following a plan made ever longer ago, left D against its preview at step 31: reported)."""
    checked = missing = 0
    for kind, seed, config in (("full-lock-right", 1, FAST), ("bang-bang", 2, {})):  # 15 Hz, 5 Hz
        armed = [False]
        env = SafetyWrapper(
            gym.make("racetrack-v0", config={"other_vehicles": 0, **config}),
            adapter=HighwayRacetrackAdapter(),
            solver=lambda role, armed=armed: SilentAfter(armed),
        )
        obs, _ = env.reset(seed=seed)
        filt = env.filter
        orig = filt._control
        log: list[bool] = []

        def control(x_k, u_o, k, clipped, budget, solves, orig=orig, filt=filt, log=log):
            book = filt._book
            got = None if book is None else filt._candidate(book, k)
            log.append(got is not None and bool(filt.design.Z.contains(x_k - got[1], tol=1e-9)))
            return orig(x_k, u_o, k, clipped, budget, solves)

        filt._control = control
        drv = Driver(kind, seed=seed)
        breach = False
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(150):
                n = len(log)
                obs, _, term, trunc, info = env.step(drv.predict(obs)[0])
                armed[0] |= info["shield"]["detection"]
                veh = env.unwrapped.vehicle
                assert veh.on_road and not veh.crashed, (kind, info["shield"])
                if len(log) > n and not breach:
                    checked += 1
                    missing += not log[-1]
                breach |= info["shield"]["assumption_breach"]
                if term or trunc:
                    break
    assert checked >= 150 and missing == 0, (checked, missing)


def test_unshielded_they_leave_the_road():
    for kind in DRIVERS:
        r = _run(_make(shielded=False), Driver(kind, seed=3), episodes=1, steps=240)
        assert r["off_road"] > 0, kind


def test_traffic_every_crash_or_off_road_step_comes_after_a_reported_breach():
    r = _run(_make(other_vehicles=2), Driver("random", seed=5), episodes=2, steps=240, seed=10)
    print("racetrack traffic:", r)
    assert r["bad_without_breach"] == 0 and r["failures"] == 0, r


@pytest.mark.slow
@pytest.mark.parametrize("kind", DRIVERS)
@pytest.mark.parametrize("config", [FAST, {"policy_frequency": 5}], ids=["15Hz", "5Hz"])
def test_drivers_stay_on_the_road_long(kind, config):
    r = _run(_make(**config), Driver(kind, seed=11), episodes=20, steps=200)
    print(kind, config, r)
    assert r["off_road"] == 0 and r["off_road_frames"] == 0 and r["crashed"] == 0 and r["failures"] == 0, r
    assert r["bad_without_breach"] == 0 and r["preview_breaches"] == 0, r


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["random", "bang-bang"])
def test_traffic_long(kind):
    r = _run(_make(other_vehicles=3), Driver(kind, seed=13), episodes=20, steps=200, seed=100)
    rate = r["breaches"] / r["steps"]
    print(f"racetrack traffic {kind}: {r}, breach rate {100 * rate:.1f}% of steps")
    assert r["bad_without_breach"] == 0 and r["failures"] == 0, r
