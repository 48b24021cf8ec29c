"""highway-v0 with continuous actions under ``HighwayEnvAdapter`` (issue 26, step 1): the proven D
against highway-env's own step, the speed band, drivers on every frame, refusals."""

from __future__ import annotations

import itertools
import math
import warnings

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0)
import numpy as np
import pytest

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayEnvAdapter
from rsca_gym.adapters.highway.highway_v0_proof import StraightRoadPhysics, proven_disturbance
from rsca_gym.design import DesignEnvelopeError

from .helpers import SilentAfter

warnings.filterwarnings("ignore", message=".*is out of date.*")


def _raw(hz: int, **config):
    cfg = {"action": {"type": "ContinuousAction"}, "vehicles_count": 0, "policy_frequency": hz, **config}
    return gym.make("highway-v0", config=cfg)


def _bound(hz: int, **kw):
    env = _raw(hz)
    env.reset(seed=0)
    ad = HighwayEnvAdapter(**kw)
    ad.on_reset(env, None, {})
    ad.design(env)
    return env, ad


def _place(env, ad, e_y: float, e_psi: float, v: float) -> None:
    veh = env.unwrapped.vehicle
    veh.position = np.array([100.0, ad._road.y_c + e_y])
    veh.heading, veh.speed = e_psi, v
    veh.crashed, veh.impact = False, None


def _measured(env, ad, e_psi: float, beta: float, v: float, a0: float, e_y: float = 0.0):
    """highway-env's own step from (e_y, e_psi, v) with the steering of beta and action a0 for the
    acceleration: ``(residual (2,), beta applied, acceleration applied)``."""
    _place(env, ad, e_y, e_psi, v)
    steer = ad.action_for(ad.steering_of(np.array([beta])))
    action = np.array([a0, steer[0]])
    b = float(ad.input_of(ad.steering(action))[0])
    acc = -5.0 + (a0 + 1.0) * 10.0 / 2.0
    x = ad.state(env)
    env.step(action)
    m = ad.model(env)
    return ad.state(env) - (m.A @ x + m.B[:, 0] * b), b, acc


@pytest.mark.parametrize("hz", [1, 5, 15])
def test_residual_function_is_highway_envs_step(hz):
    """The proof's residual equals highway-env's step as the adapter reads it (random states,
    every band corner), to 1e-12; a heading updated before the position is caught."""
    env, ad = _bound(hz, speed_band=0.5 if hz > 1 else 0.0)
    phys = ad.physics(env, ad._band)
    rng = np.random.default_rng(hz)
    worst = worst_bug = 0.0

    class HeadingFirst(StraightRoadPhysics):  # a planted bug: the frame's turn before its move
        def residual(self, e_psi, beta, v0, a):
            A, B = self.linear_model()
            y, h, v = 0.0 * e_psi, e_psi, v0
            for _ in range(self.frames):
                h = h + v * np.sin(beta) * self.dt / (self.L / 2)
                y = y + v * self.dt * np.sin(h + beta)
                v = v + a * self.dt
            return [y - (A[0, 1] * e_psi + B[0, 0] * beta), h - (A[1, 1] * e_psi + B[1, 0] * beta)]

    bug = HeadingFirst(*(getattr(phys, f) for f in StraightRoadPhysics.__dataclass_fields__))
    lo, hi = phys.box()
    for _ in range(40):
        z = rng.uniform(lo, hi)
        a0 = float(np.clip(z[3] / 5.0, -1, 1))
        r, b, acc = _measured(env, ad, z[0], z[1], z[2], a0, e_y=rng.uniform(-5, 5))
        worst = max(worst, float(np.max(np.abs(r - np.array(phys.residual(z[0], b, z[2], acc))))))
        worst_bug = max(worst_bug, float(np.max(np.abs(r - np.array(bug.residual(z[0], b, z[2], acc))))))
    assert worst < 1e-12
    assert worst_bug > 1e-4


@pytest.mark.parametrize("hz,band", [(5, 0.5), (5, 1.0), (15, 1.0), (1, 0.0), (1, 0.1)])
def test_proven_d_is_tight_and_holds_at_sampled_and_vertex_states(hz, band):
    """D bounds |residual| at every vertex of the domain and 2,000 random points (highway-env's
    own step on 60 of them), and is within 2 % (+ the float allowance) of a value attained."""
    env, ad = _bound(hz, speed_band=band)
    phys = ad.physics(env, band)
    D, attained, boxes = proven_disturbance(phys)
    assert np.all(D <= 1.0201 * attained + 2e-11) and boxes > 0
    pts = np.vstack([phys.vertices(), phys.sample(2000, np.random.default_rng(7))])
    r = np.abs(np.stack(phys.residual(*pts.T), axis=1))
    assert np.all(r <= D)
    assert np.max(r, axis=0) @ np.ones(2) > 0.9 * attained.sum()  # the vertices reach the maximum
    for z in pts[:: len(pts) // 60]:
        a0 = float(np.clip(z[3] / 5.0, -1, 1))
        res, _, _ = _measured(env, ad, z[0], z[1], z[2], a0)
        assert np.all(np.abs(res) <= D)


class Driver:
    def __init__(self, kind: str, seed: int = 0) -> None:
        self.kind, self.rng = kind, np.random.default_rng(seed)

    def __call__(self, k: int) -> np.ndarray:
        if self.kind == "random":
            return self.rng.uniform(-1, 1, 2)
        if self.kind == "full-throttle-full-lock":
            return np.array([1.0, 1.0])
        if self.kind == "brake-full-lock-right":
            return np.array([-1.0, -1.0])
        return np.array([self.rng.choice([-1.0, 1.0]), 1.0 if (k // 4) % 2 else -1.0])  # bang-bang


def _run(hz: int, kind: str, steps: int, shielded: bool = True, seed: int = 0, armed: list | None = None) -> dict:
    raw = _raw(hz)
    solver = {} if armed is None else {"solver": lambda role: SilentAfter(armed)}
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter(), **solver) if shielded else raw
    env.reset(seed=seed)
    u = raw.unwrapped
    veh = u.vehicle
    L, W = veh.LENGTH, veh.WIDTH
    lanes = u.road.network.lanes_list()
    y_lo, y_hi = min(la.start[1] for la in lanes) - 2.0, max(la.start[1] for la in lanes) + 2.0
    out = {"frames": 0, "off_frames": 0, "crashes": 0, "breaches": 0, "band_frames": 0, "steps": 0, "switches": 0}
    out["silent_switches"] = out["outside_domain"] = out["controller_switches"] = 0
    was_controller = False
    out.update(v_min=math.inf, v_max=-math.inf)
    step = veh.step

    def each_frame(dt):
        step(dt)
        out["frames"] += 1
        reach = W / 2 * abs(math.cos(veh.heading)) + L / 2 * abs(math.sin(veh.heading))
        out["off_frames"] += not (y_lo <= veh.position[1] - reach and veh.position[1] + reach <= y_hi)
        band = env.adapter.speed_range() if shielded else (-math.inf, math.inf)  # the band in force this step
        out["band_frames"] += not (band[0] <= veh.speed <= band[1])
        out["v_min"], out["v_max"] = min(out["v_min"], veh.speed), max(out["v_max"], veh.speed)

    veh.step = each_frame
    drv = Driver(kind, seed)
    for k in range(steps):
        e_psi, v0 = (float(env.adapter.state(raw)[1]), float(veh.speed)) if shielded else (0.0, 0.0)
        _, _, term, trunc, info = env.step(drv(k).astype(np.float32))
        out["steps"] += 1
        out["crashes"] += bool(veh.crashed)
        if shielded:
            # the step the shield took lies in its proof's domain (the design in force certified it)
            ad = env.adapter
            beta = float(np.arctan(0.5 * np.tan(veh.action["steering"])))
            phys = ad.physics(raw, ad._band, ad.centre())
            out["outside_domain"] += not phys.contains(e_psi, beta, v0, float(veh.action["acceleration"]))
            sh = info["shield"]
            out["breaches"] += sh["assumption_breach"]
            out["switches"] += sh["design_switched"]
            if armed is not None:
                out["silent_switches"] += armed[0] and sh["design_switched"]
                armed[0] |= sh["detection"]
            # only to a band that certified the agent, or from Controller mode to the new band's Controller
            assert (
                not sh["design_switched"]
                or sh["mode"] == "operating"
                or (was_controller and sh["mode"] == "controller")
            )
            out["controller_switches"] += sh["design_switched"] and sh["mode"] == "controller"
            was_controller = sh["mode"] in ("backup", "controller")
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("hz,steps", [(1, 40), (5, 80), (15, 90)])
@pytest.mark.parametrize("kind", ["random", "full-throttle-full-lock", "brake-full-lock-right", "bang-bang"])
def test_drivers_keep_the_footprint_on_the_road_on_every_frame(hz, steps, kind):
    """Shielded: no frame with a corner of the car off the road, the speed in its band on every
    frame, no breach of the monitor; unshielded, the full-lock drivers leave the road."""
    out = _run(hz, kind, steps)
    assert out["frames"] == out["steps"] * (15 // hz)
    assert out["off_frames"] == 0 and out["crashes"] == 0 and out["breaches"] == 0 and out["band_frames"] == 0
    assert out["outside_domain"] == 0
    assert 20.0 <= out["v_min"] and out["v_max"] <= 30.0  # the ladder's range
    if kind != "random" and kind != "bang-bang":
        assert _run(hz, kind, steps, shielded=False)["off_frames"] > 0


def test_acceleration_is_clipped_to_the_band_and_steering_is_untouched():
    """Full throttle rides the band's top without crossing it; the certified steering is what
    highway-env applies (bit for bit); a finalize_action that changes it is refused."""
    raw = _raw(5)
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter(speed_band=0.5, speeds=None))  # one band
    env.reset(seed=1)
    lo, hi = env.adapter.speed_range()
    seen = []
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        sh = info["shield"]
        v = raw.unwrapped.vehicle.speed
        seen.append(v)
        assert lo <= v <= hi
        assert np.array_equal(sh["u_applied"], env.adapter.input_of(env.adapter.steering(np.array([0.0, 0.0]))))
    assert max(seen) > hi - 1e-9 and info["shield"]["acceleration_clipped"]

    class Tamper(HighwayEnvAdapter):
        def finalize_action(self, env, action, requested):
            out, c = super().finalize_action(env, action, requested)
            out[1] += 1e-12  # a hair more steering than certified
            return out, c

    env = SafetyWrapper(_raw(5), adapter=Tamper())
    env.reset(seed=0)
    with pytest.raises(RuntimeError, match="finalize_action changed the certified input"):
        env.step(np.array([0.3, 0.5], dtype=np.float32))


def test_refusals_name_what_is_not_covered():
    """Traffic with ``traffic="refuse"``, a discrete action, and a speed band without a design at 1 Hz
    are refused with one clear message; the 1 Hz default takes ±0.5 m/s, the widest band with a
    design."""
    with pytest.raises(ValueError, match=r"traffic='refuse'.*50 other vehicles.*vehicles_count"):
        SafetyWrapper(
            gym.make("highway-v0", config={"action": {"type": "ContinuousAction"}}),
            adapter=HighwayEnvAdapter(traffic="refuse"),
        ).reset(seed=0)
    with pytest.raises(ValueError, match="traffic must be"):
        HighwayEnvAdapter(traffic="ignore")
    with pytest.raises(ValueError, match="brake"):
        HighwayEnvAdapter(following={"brake": -1.0})
    with pytest.raises(ValueError, match="ContinuousAction"):
        SafetyWrapper(gym.make("highway-v0", config={"vehicles_count": 0}), adapter=HighwayEnvAdapter()).reset(seed=0)
    with pytest.raises(DesignEnvelopeError, match=r"1 Hz, v = 25.0 ± 1.0 m/s.*widest band .* is ±0.5 m/s"):
        SafetyWrapper(_raw(1), adapter=HighwayEnvAdapter(speed_band=1.0)).reset(seed=0)
    env = SafetyWrapper(_raw(1), adapter=HighwayEnvAdapter())
    env.reset(seed=0)
    assert env.adapter.speed_range() == (24.5, 25.5)
    with pytest.raises(ValueError, match="speed_band"):
        HighwayEnvAdapter(speed_band=-1.0)


@pytest.mark.parametrize("hz", [1, 5])
def test_frame_margin_bounds_every_frame_between_instants(hz):
    """From random states, with the slip and acceleration at their caps: every frame's e_y lies
    within ``frame_margin`` of the interval of the two instants' e_y, and the margin is needed
    (frames exceed the interval by more than a tenth of it: the bound ignores that both instants'
    headings lie in X, which keeps the worst case, a turn through the road's direction, away)."""
    band = 0.0 if hz == 1 else 0.5
    env, ad = _bound(hz, speed_band=band)
    phys = ad.physics(env, band)
    m = ad.frame_margin(env, band)
    lo, hi = phys.box()
    rng = np.random.default_rng(3)
    veh = env.unwrapped.vehicle
    ys = []
    step = veh.step

    def each_frame(dt):
        step(dt)
        ys.append(float(veh.position[1]))

    veh.step = each_frame
    worst = 0.0
    for _ in range(60):
        z = np.where(rng.random(4) < 0.7, np.where(rng.random(4) < 0.5, lo, hi), rng.uniform(lo, hi))
        _place(env, ad, 0.0, z[0], z[2])
        y0 = float(veh.position[1])
        ys.clear()
        steer = ad.action_for(ad.steering_of(np.array([z[1]])))
        env.step(np.array([float(np.clip(z[3] / 5.0, -1, 1)), steer[0]]))
        excess = max(max(ys) - max(y0, ys[-1]), min(y0, ys[-1]) - min(ys))
        assert excess <= m
        worst = max(worst, excess)
    assert worst > 0.1 * m


def test_proof_domain_covers_every_acceleration_the_clip_applies():
    """Full throttle and full brake from the band's edges and from inside it: the accelerations
    the clip applies lie inside the proof's domain (which is what makes D cover them) and ride its
    edge (the domain is no wider than the clip)."""
    env, ad = _bound(5, speed_band=0.2)
    lo_v, hi_v = ad.speed_range()
    phys = ad.physics(env, 0.2)
    for v, want in ((lo_v, 1.0), (hi_v, -1.0), (lo_v, -1.0), (hi_v, 1.0), (lo_v + 0.1, 1.0), (lo_v + 0.1, -1.0)):
        _place(env, ad, 0.0, 0.0, v)
        out, clipped = ad.finalize_action(env, np.array([0.0, 0.0]), np.array([want, 0.0]))
        acc = -5.0 + (out[0] + 1.0) * 10.0 / 2.0
        a_lo, a_hi = phys.accel_bounds(float(env.unwrapped.vehicle.speed))
        assert clipped and a_lo <= acc <= a_hi
        assert min(acc - a_lo, a_hi - acc) < 1e-6
        if (v, want) in ((lo_v, 1.0), (hi_v, -1.0)):
            assert abs(acc) > 0.99 * 2 * 0.2 / (3 / 15)  # the full width of the band in one step
        if (v, want) in ((lo_v, -1.0), (hi_v, 1.0)):
            assert acc == 0.0 and (-a_lo if want < 0 else a_hi) < 1e-8  # no braking from the bottom in the domain


@pytest.mark.parametrize("hz", [5, 15])
def test_the_ladder_of_bands_takes_full_throttle_to_the_top_and_full_brake_to_the_bottom(hz):
    """Full throttle climbs band by band to the ladder's top (30 m/s) and full brake back to its
    bottom; each switch only where the new band certified the agent, the speed in the band in force
    on every frame, no breach; proposing changes nothing in the adapter."""
    raw = _raw(hz)
    ad = HighwayEnvAdapter()
    env = SafetyWrapper(raw, adapter=ad)
    env.reset(seed=2)
    veh = raw.unwrapped.vehicle
    steps = 50 if hz == 5 else 120
    switches = {"up": 0, "down": 0}
    for phase, acc in (("up", 1.0), ("down", -1.0)):
        for _ in range(steps):
            a = np.array([acc, 0.0])
            before = {k: v for k, v in vars(ad).items() if k not in ("_designs",)}
            ep = ad.propose_episode(raw, 0, a)
            assert {k: v for k, v in vars(ad).items() if k not in ("_designs",)}.keys() == before.keys()
            assert all(vars(ad)[k] is before[k] or vars(ad)[k] == before[k] for k in before if k != "_designs")
            assert ep is None or ep.key[1] == ad._j + (1 if acc > 0 else -1)
            _, _, _, _, info = env.step(a.astype(np.float32))
            lo, hi = ad.speed_range()
            assert lo <= veh.speed <= hi and not info["shield"]["assumption_breach"]
            switches[phase] += info["shield"]["design_switched"]
        target = 30.0 if phase == "up" else 20.0
        assert abs(veh.speed - target) < 1e-6, (phase, veh.speed)
    dv = ad._band
    centres = sorted({ad.centre(j) for j in range(-50, 51)})  # the ladder's bands, the outermost reaching 20 and 30
    assert centres[0] - dv == 20.0 and centres[-1] + dv == 30.0
    assert switches["up"] == sum(c > 25.0 for c in centres) and switches["down"] == len(centres) - 1


@pytest.mark.parametrize("hz", [5, 15])
def test_no_sampled_residual_exceeds_the_proven_d(hz):
    """The exploration driver unshielded (fresh seeds), its steering clipped to U and its
    acceleration to the band (as the shield sends them): every residual of a step in the proof's
    domain (it starts in X, its nominal next heading within the cap) lies inside the proven D, and
    the largest reaches a sizeable share of it."""
    env, ad = _bound(hz)
    D, _, _ = ad.proven_box(env)
    X, U = ad.shield_boxes(env)
    worst = np.zeros(2)
    for seed in (101, 102):
        env.reset(seed=seed)
        ad.on_reset(env, None, {})
        ad.design(env)
        pol = ad.exploration_policy(env, seed)
        for _ in range(60 if hz == 5 else 150):
            a, _ = pol.predict(None)
            u = np.clip(ad.to_input(a), U.lb, U.ub)
            action, _ = ad.finalize_action(env, ad.to_action(u), a)
            b = ad.to_input(action)
            x = ad.state(env)
            m = ad.model(env)
            v0 = float(env.unwrapped.vehicle.speed)
            env.step(action)
            inside = ad.physics(env, ad._band).contains(
                x[1], b[0], v0, float(env.unwrapped.vehicle.action["acceleration"])
            )
            if X.contains(x, tol=0.0) and inside:
                r = np.abs(ad.state(env) - (m.A @ x + m.B @ b))
                assert np.all(r <= D), (r, D)
                worst = np.maximum(worst, r)
    assert np.all(worst > 0.2 * D)


@pytest.mark.parametrize("hz,steps", [(5, 80), (15, 120)])
@pytest.mark.parametrize("kind", ["random", "full-throttle-full-lock", "bang-bang"])
def test_a_solver_that_goes_silent_after_the_first_detection_keeps_the_car_on_the_road(hz, steps, kind):
    """Every QP times out from the first detection on (the Controller follows the Theorem's
    candidate; a band switch would need a new QP): no frame off the road, the speed in its band,
    no breach, and no band switch after the solver went silent."""
    armed = [False]
    out = _run(hz, kind, steps, armed=armed)
    assert armed[0], "the driver never triggered a detection"
    assert out["off_frames"] == 0 and out["crashes"] == 0 and out["breaches"] == 0 and out["band_frames"] == 0
    assert out["silent_switches"] == 0 and out["outside_domain"] == 0  # the candidate's steps too


def test_what_reset_checks_is_watched_at_run_time_and_speed_limits_are_refused():
    """A vehicle put on the road mid-episode, a speed pushed out of its band (into the next band's,
    which must not switch) and the car moved sideways, each behind the shield's back, are reported
    as breaches; an action speed_range narrower than the ladder is refused."""
    from highway_env.vehicle.behavior import IDMVehicle

    raw = _raw(5)
    env = SafetyWrapper(raw, adapter=HighwayEnvAdapter())
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
    assert not info["shield"]["assumption_breach"]
    u = raw.unwrapped
    u.road.vehicles.append(IDMVehicle(u.road, u.vehicle.position + np.array([60.0, 0.0]), 0.0, 20.0))
    _, _, _, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
    assert info["shield"]["assumption_breach"]
    u.road.vehicles.pop()
    env.reset(seed=0)
    u.vehicle.speed += 3.0
    _, _, _, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
    assert info["shield"]["assumption_breach"] and not info["shield"]["design_switched"]
    env.reset(seed=0)
    env.step(np.array([0.0, 0.0], dtype=np.float32))
    u.vehicle.position = u.vehicle.position + np.array([0.0, 0.3])  # the car moved between two steps
    _, _, _, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
    assert info["shield"]["assumption_breach"]
    cfg = {"action": {"type": "ContinuousAction", "speed_range": [22, 28]}, "vehicles_count": 0, "policy_frequency": 5}
    with pytest.raises(ValueError, match="speed limits"):
        SafetyWrapper(gym.make("highway-v0", config=cfg), adapter=HighwayEnvAdapter()).reset(seed=0)
    env = SafetyWrapper(gym.make("highway-v0", config=cfg), adapter=HighwayEnvAdapter(speeds=(23.0, 27.0)))
    env.reset(seed=0)


@pytest.mark.parametrize("hz,steps", [(5, 120), (1, 40)])
def test_from_controller_mode_the_ladder_is_climbed_by_the_new_bands_controller(hz, steps):
    """Full throttle with full lock: detected at once, its steering never certifiable again, yet its
    acceleration climbs the ladder to 30 m/s (and full brake down to 20), each switch handing the
    car to the new band's Controller from a plan verified at that state; every frame on the road,
    the speed in the band in force, no breach, every step inside its band's proof domain."""
    for kind, end in (("full-throttle-full-lock", 30.0), ("brake-full-lock-right", 20.0)):
        out = _run(hz, kind, steps)
        assert out["off_frames"] == 0 and out["crashes"] == 0 and out["breaches"] == 0 and out["band_frames"] == 0
        assert out["outside_domain"] == 0
        assert out["controller_switches"] == out["switches"] > 0
        assert abs((out["v_max"] if end > 25 else out["v_min"]) - end) < 1e-6, (kind, out)


@pytest.mark.parametrize("hz,band", [(1, 0.5), (5, 2.0), (5, 0.5), (15, 1.0), (15, 0.0)])
def test_the_proofs_cells_cover_the_domain_also_at_their_cuts(hz, band):
    """The cells tile e_psi in [-h, h] and v_0 in the band without a gap, and in the cell a point
    falls in (both cells at a cut) the affine bounds of beta and a contain the true ones, at random
    points and within a few ulps of every cut and end (where a rounded cut could put a point in the
    cell of the wrong formula)."""
    env, ad = _bound(hz, speed_band=band)
    phys = ad.physics(env, band)
    lo, hi = phys.cells()
    rng = np.random.default_rng(hz)
    for var, bounds, coef in ((0, phys.slip_bounds, slice(4, 8)), (2, phys.accel_bounds, slice(8, 12))):
        spans = sorted({(float(a), float(b)) for a, b in zip(lo[:, var], hi[:, var], strict=True)})
        assert spans[0][0] == (-phys.h if var == 0 else phys.v_c - phys.dv)
        assert spans[-1][1] == (phys.h if var == 0 else phys.v_c + phys.dv)
        assert all(p[1] == q[0] for p, q in itertools.pairwise(spans))  # no gap, no overlap
        cuts = np.array([c for sp in spans for c in sp])
        near = np.concatenate([cuts + k * np.spacing(cuts) for k in (-3, -1, 0, 1, 3)])
        xs = np.concatenate([rng.uniform(spans[0][0], spans[-1][1], 500), near])
        xs = xs[(xs >= spans[0][0]) & (xs <= spans[-1][1])]
        true_lo, true_hi = bounds(xs)
        for i in range(len(lo)):
            inside = (lo[i, var] <= xs) & (xs <= hi[i, var])
            l0, l1, u0, u1 = lo[i, coef]
            x = xs[inside]
            assert np.all(l0 + l1 * x <= true_lo[inside] + 1e-12 * (1 + np.abs(true_lo[inside])))
            assert np.all(u0 + u1 * x >= true_hi[inside] - 1e-12 * (1 + np.abs(true_hi[inside])))
