"""highway-env's racetrack-v0 under the shield (issue 14): geometry, refusals, drivers, traffic."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers racetrack-v0)
import numpy as np
import pytest

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayRacetrackAdapter
from rsca_gym.design import DesignEnvelopeError

FAST = {"policy_frequency": 15}  # the configuration the default D was measured for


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
    env = gym.make("racetrack-v0", config={"other_vehicles": other_vehicles, **FAST, **config})
    return SafetyWrapper(env, adapter=HighwayRacetrackAdapter()) if shielded else env


def _run(env, driver, episodes: int, steps: int, seed: int = 0) -> dict:
    out = {"steps": 0, "off_road": 0, "crashed": 0, "breaches": 0, "bad_without_breach": 0, "failures": 0}
    out["max_residual_share"], out["preview_breaches"] = 0.0, 0
    D = np.asarray(HighwayRacetrackAdapter().disturbance_bound)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the monitor warns once per kind of breach
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            breach_seen = False
            for _ in range(steps):
                obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
                veh = env.unwrapped.vehicle
                bad = (not veh.on_road) or veh.crashed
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
                    if not sh["assumption_breach"] or sh["preview_breach"]:  # residuals inside D unless reported
                        share = np.abs(env.monitor.last_residual) / D
                        assert np.all(share <= 1.0 + 1e-6), share
                        out["max_residual_share"] = max(out["max_residual_share"], float(share.max()))
                if term or trunc:
                    break
    return out


def test_the_track_and_its_holes_match_highway_envs_road():
    """Every point highway-env counts as off-road inside the shield's road bound lies in one of the
    holes the adapter avoids (checked with highway-env's own closest-lane test on a grid)."""
    env = _make()
    obs, info = env.reset(seed=0)
    ad = env.adapter
    tr, net = ad.track, env.unwrapped.road.network
    e = ad.edge_limit(env)
    assert tr.holes and tr.deviation < 0.4 and abs(abs(tr.turn) - 2 * math.pi) < 1e-9
    missed = found = 0
    for s in np.arange(0.0, tr.length, 3.0):
        h = float(tr.heading_at(s))
        i = int(np.searchsorted(tr.s, s)) % tr.x.size
        for ey in np.arange(-e, e + 1e-9, 0.02):
            p = np.array([tr.x[i] - ey * math.sin(h), tr.y[i] + ey * math.cos(h)])
            if net.get_lane(net.get_closest_lane_index(p, h)).on_lane(p):
                continue
            found += 1
            ps, pe, _ = tr.project(p)
            missed += not any(a <= ps <= b and lo <= pe <= hi for a, b, lo, hi in tr.holes)
    assert found > 0 and missed == 0, (found, missed)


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
        for s in tr.s[curved][::3]:
            for e in np.linspace(e_lo, e_hi, 5):
                for tilt in (-t, 0.0, t):
                    worst = max(worst, _corner_reach(tr, float(s), float(e), tilt, length, width))
        over.append((worst, declared / 2))
    assert all(w <= half for w, half in over), over
    # and the scaling is what makes it hold: an unscaled length would be exceeded on the curves
    assert any(w > math.hypot(case[0], case[1]) / 2 for (w, _), case in zip(over, cases, strict=True)), over


def test_the_default_5_hz_configuration_is_refused_with_the_measured_numbers():
    env = SafetyWrapper(gym.make("racetrack-v0"), adapter=HighwayRacetrackAdapter())
    with pytest.raises(DesignEnvelopeError, match=r"policy_frequency.*0\.121"):
        env.reset(seed=0)


@pytest.mark.parametrize("kind", DRIVERS)
def test_drivers_stay_on_the_road_under_the_shield(kind):
    """No off-road step, crash or Controller failure; the only breaches reported are the preview
    leaving Psi (at 15 Hz the design's Psi is 0.13 rad/s and the preview reaches 0.141 near some
    curvature changes: a few steps per lap, reported, not hidden; no design exists at 0.141)."""
    r = _run(_make(), Driver(kind, seed=3), episodes=1, steps=240)
    assert r["off_road"] == 0 and r["crashed"] == 0 and r["failures"] == 0, r
    assert r["breaches"] == r["preview_breaches"] <= 0.03 * r["steps"], r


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
def test_drivers_stay_on_the_road_long(kind):
    r = _run(_make(), Driver(kind, seed=11), episodes=20, steps=200)
    print(kind, r)
    assert r["off_road"] == 0 and r["crashed"] == 0 and r["failures"] == 0, r
    assert r["breaches"] == r["preview_breaches"] <= 0.03 * r["steps"], r


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["random", "bang-bang"])
def test_traffic_long(kind):
    r = _run(_make(other_vehicles=3), Driver(kind, seed=13), episodes=20, steps=200, seed=100)
    rate = r["breaches"] / r["steps"]
    print(f"racetrack traffic {kind}: {r}, breach rate {100 * rate:.1f}% of steps")
    assert r["bad_without_breach"] == 0 and r["failures"] == 0, r
