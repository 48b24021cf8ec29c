"""The proven disturbance box (issue 30): the interval arithmetic, the branch and bound, the
residual function against highway-env, the shipped certificate, and the shield on it."""

import math
import warnings
from dataclasses import replace

import gymnasium as gym
import highway_env  # noqa: F401  (registers lane-keeping-v0)
import numpy as np
import pytest

from rsca_gym import interval as iv
from rsca_gym.adapters.highway import HighwayLaneKeepingAdapter
from rsca_gym.adapters.highway import lane_keeping_proof as lkp
from rsca_gym.bound import box_vertices, prove_max_abs
from rsca_gym.design import DesignEnvelopeError


# ---------------------------------------------------------------- interval arithmetic
def _boxes(rng, n, lo, hi, width):
    a = rng.uniform(lo, hi, n)
    return a, a + rng.uniform(0, width, n)


from tests.function_table import FUNCS  # noqa: E402


@pytest.mark.parametrize("name", sorted(FUNCS))
def test_interval_encloses_values_and_slopes(name):
    """Dense samples of the function and its finite-difference slopes lie inside the enclosures
    (crests and troughs inside the interval included)."""
    f_iv, f_np, (lo, hi), width = FUNCS[name]
    rng = np.random.default_rng(3)
    a, b = _boxes(rng, 400, lo, hi, width)
    (X,) = iv.variables(a[:, None], b[:, None])
    Y = f_iv(X)
    for k in range(a.size):
        t = np.linspace(a[k], b[k], 3001)
        v = f_np(t)
        assert v.min() >= Y.lo[k] and v.max() <= Y.hi[k], (name, a[k], b[k])
        slope = np.diff(v) / np.diff(t)
        tol = 1e-9 + 4e-16 * np.abs(v).max() / np.diff(t).min()  # the samples' own rounding
        assert slope.min() >= Y.glo[k, 0] - tol and slope.max() <= Y.ghi[k, 0] + tol, (name, a[k], b[k])


def test_sin_of_an_interval_containing_a_crest_reaches_one():
    (X,) = iv.variables(np.array([[1.5]]), np.array([[1.6]]))  # pi/2 inside
    assert iv.sin(X).hi[0] == 1.0 and iv.cos(X).lo[0] < math.cos(1.6)


def test_outward_rounding_keeps_the_real_sum():
    """0.1 + 0.2 is not 0.3 in floats; the enclosure contains the real sum either way."""
    (X,) = iv.variables(np.array([[0.1]]), np.array([[0.1]]), grad=False)
    Y = X + 0.2
    assert Y.lo[0] < 0.30000000000000004 and Y.hi[0] > 0.3 and Y.lo[0] < 0.3


def test_piecewise_linear_encloses_np_interp():
    rng = np.random.default_rng(0)
    xs = np.cumsum(rng.uniform(0.01, 0.2, 300))
    ys = np.sin(xs) + rng.normal(0, 0.05, 300)
    P = iv.PiecewiseLinear(xs, ys)
    a, b = _boxes(rng, 300, xs[0] - 1, xs[-1] + 1, 3.0)
    (X,) = iv.variables(a[:, None], b[:, None])
    Y = P(X)
    for k in range(a.size):
        t = np.linspace(a[k], b[k], 4001)
        v = np.interp(t, xs, ys)
        assert v.min() >= Y.lo[k] and v.max() <= Y.hi[k]
        s = np.diff(v) / np.diff(t)
        tol = 1e-12 + 4e-16 * np.abs(v).max() / np.diff(t).min()  # the samples' own rounding
        assert s.min() >= Y.glo[k, 0] - tol and s.max() <= Y.ghi[k, 0] + tol


# ---------------------------------------------------------------- branch and bound
def test_bound_on_functions_with_known_maxima():
    """|sin(x) cos(y)| <= 1 attained at (pi/2, 0); |x y - 1| on [0, 2]^2 is 3 at (2, 2); the bound
    holds and is within the tolerance of the truth."""

    def f(x, y):
        return [iv.sin(x) * iv.cos(y), x * y - 1.0]

    res = prove_max_abs(f, [0.0, -1.0], [2.0, 2.0], rel_tol=0.01)
    truth = np.array([1.0, 3.0])
    assert res.converged
    assert np.all(res.upper >= truth) and np.all(res.upper <= 1.01 * truth * (1 + 1e-9))
    assert np.all(res.lower <= truth)


def test_bound_is_never_below_a_sampled_value():
    """A wiggly function of four variables: no sample exceeds the proven bound."""

    def f(a, b, c, d):
        return [iv.arctan(a * b) + iv.sin(c * 3.0) * d - 0.3 * a * d]

    lo, hi = np.array([-1.0, -2.0, 0.0, -1.0]), np.array([1.0, 2.0, 2.0, 1.0])
    res = prove_max_abs(f, lo, hi, rel_tol=0.05)
    z = np.random.default_rng(5).uniform(lo, hi, (200_000, 4))
    v = np.abs(f(*z.T)[0])
    assert v.max() <= res.upper[0] and res.converged


def test_out_of_budget_is_still_a_bound_but_not_converged():
    def f(x, y):
        return [iv.sin(x * 7.0) * iv.cos(y * 5.0) + x * y]

    res = prove_max_abs(f, [-3.0, -3.0], [3.0, 3.0], rel_tol=1e-12, max_boxes=300, batch=64)
    assert not res.converged
    assert res.upper[0] >= 9.0  # |x y| alone reaches 9 at the corners


# ---------------------------------------------------------------- the lane-keeping residual
@pytest.fixture(scope="module")
def lk():
    warnings.filterwarnings("ignore", message=".*is out of date.*")
    env = gym.make("lane-keeping-v0")
    ad = HighwayLaneKeepingAdapter()
    obs, info = env.reset(seed=0)
    ad.on_reset(env, obs, info)
    return env, ad


def test_the_residual_function_is_highway_envs_step(lk):
    """The transcription agrees with highway-env's own step to ~1e-14 on fresh random states."""
    env, ad = lk
    phys = lkp.LaneKeepingPhysics.from_env(env, ad)
    lo, hi = lkp.proof_domain(env, ad)
    assert lkp.conformance(env, ad, phys, lo, hi, n=64, seed=2024) <= lkp.CONFORMANCE_TOL


_TRUE_DERIV = lkp.LaneKeepingPhysics._deriv


def _flip_sign(self, th, vy, r, delta):
    out = list(_TRUE_DERIV(self, th, vy, r, delta))
    out[3] = out[3] + 2.0 * r * self.v  # - r v  ->  + r v
    return tuple(out)


def _drop_term(self, th, vy, r, delta):
    out = list(_TRUE_DERIV(self, th, vy, r, delta))
    t_r = iv.arctan((vy - self.l_r * r) / self.v)
    out[4] = out[4] - self.l_r * (2.0 * self.C_r) * t_r / self.I_z  # the rear tyre's yaw moment dropped
    return tuple(out)


@pytest.mark.parametrize("bug", [_flip_sign, _drop_term], ids=["sign", "dropped-term"])
def test_a_bug_planted_in_the_residual_makes_the_proof_fail(lk, monkeypatch, bug):
    env, ad = lk
    monkeypatch.setattr(lkp.LaneKeepingPhysics, "_deriv", bug)
    with pytest.raises(lkp.ProofError, match="differs from highway-env"):
        lkp.compute_proven_box(env, ad, max_boxes=1000)


def _spot_checked_certificate(env, ad):
    """A certificate that passes ``check_certificate`` (the minimax model, its vertex maxima as the
    attained values, twice them as the bound): what a stored entry looks like, without the proof."""
    phys = lkp.LaneKeepingPhysics.from_env(env, ad)
    lo, hi = lkp.proof_domain(env, ad)
    A, B, E, worst = lkp.fit_minimax_model(phys, lo, hi)
    fit = replace(phys, A=A, B=B, E=E)
    corners = box_vertices(lo[:5], hi[:5])
    s = np.linspace(lo[5], hi[5], 311)
    pts = np.c_[np.repeat(corners, s.size, 0), np.tile(s, corners.shape[0])]
    at = np.abs(np.array(fit.residual(*pts.T))).T
    k = np.argmax(at, axis=0)
    return lkp.ProvenBox(
        bound=2.0 * at[k, np.arange(4)],
        attained=at[k, np.arange(4)],
        argmax=pts[k],
        A=A,
        B=B,
        E=E,
        fit_worst=worst,
        s_range=np.array([lo[5], hi[5]]),
        boxes=1,
        seconds=0.0,
        converged=True,
    )


def test_a_tampered_certificate_is_rebuilt_not_trusted(lk, monkeypatch, tmp_path):
    """A cached certificate whose bound was lowered (or whose model was altered) fails its re-check,
    and ``proven_box`` rebuilds instead of trusting it (one warning)."""
    env, ad = lk
    cert = _spot_checked_certificate(env, ad)
    lkp.check_certificate(cert, env, ad)  # the untampered one passes
    phys = lkp.LaneKeepingPhysics.from_env(env, ad)
    inputs = lkp.proof_inputs(env, ad, phys)
    from rsca_gym.design_cache import cache_key

    for tamper in ("bound", "model"):
        bad = cert.bound * (0.3 if tamper == "bound" else 1.0)
        A = cert.A * (1.0 if tamper == "bound" else 1.02)
        forged = lkp.ProvenBox(**{**cert.__dict__, "bound": bad, "A": A})
        with pytest.raises(lkp.ProofError):
            lkp.check_certificate(forged, env, ad)
        monkeypatch.setenv("RSCA_GYM_CACHE", str(tmp_path))
        monkeypatch.setattr(lkp, "SHIPPED", tmp_path / "none")
        (tmp_path / "proofs").mkdir(exist_ok=True)
        (tmp_path / "proofs" / f"lane_keeping_{cache_key(inputs)}.json").write_text(forged.to_json(inputs))
        monkeypatch.setattr(lkp, "compute_proven_box", lambda *a, **k: cert)
        with pytest.warns(UserWarning, match="not usable"):
            got = lkp.proven_box(env, ad, progress=False)
        assert got is cert  # rebuilt (here: the stub), never the forged one
    # and an intact stored entry is loaded as it is
    (tmp_path / "proofs" / f"lane_keeping_{cache_key(inputs)}.json").write_text(cert.to_json(inputs))
    monkeypatch.setattr(lkp, "compute_proven_box", lambda *a, **k: pytest.fail("recomputed an intact entry"))
    got = lkp.proven_box(env, ad, progress=False)
    assert np.array_equal(got.bound, cert.bound) and np.array_equal(got.A, cert.A)


def test_no_design_names_the_blocking_component(lk):
    env, ad = lk
    big = HighwayLaneKeepingAdapter(np.array([0.002, 0.2, 0.002, 0.02]))
    with pytest.raises(DesignEnvelopeError, match="largest D that works is about"):
        big.design(env)


def test_bad_disturbance_bound_arguments_are_refused():
    with pytest.raises(ValueError, match="proven"):
        HighwayLaneKeepingAdapter("measured")
    with pytest.raises(ValueError, match="minimax"):
        HighwayLaneKeepingAdapter("proven", model_fit="rk4")
    with pytest.raises(ValueError, match="model_fit"):
        HighwayLaneKeepingAdapter(model_fit="exact")


def test_a_proof_on_a_corner_of_the_domain_holds_for_dense_samples(lk):
    """The whole pipeline on a small corner of X x U x s (seconds): the proven bound is above every
    one of 100,000 samples of the residual there, vertices included, and close to the largest."""
    env, ad = lk
    phys = lkp.LaneKeepingPhysics.from_env(env, ad)
    lo, hi = lkp.proof_domain(env, ad)
    sub_lo = np.r_[0.8 * hi[:5], 40.0]
    sub_hi = np.r_[hi[:5], 41.0]
    sub_lo[2], sub_hi[2] = lo[2], 0.8 * lo[2]  # e_psi against the others: the largest slip
    corners = box_vertices(sub_lo, sub_hi)
    res = prove_max_abs(phys.residual, sub_lo, sub_hi, rel_tol=0.05, max_boxes=200_000, seed_points=corners)
    assert res.converged
    rng = np.random.default_rng(6)
    z = np.r_[rng.uniform(sub_lo, sub_hi, (100_000, 6)), corners]
    d = np.abs(np.array(phys.residual(*z.T))).max(axis=1)
    assert np.all(d <= res.upper), (d, res.upper)
    assert np.all(d >= res.upper / 1.06)


def test_the_foot_point_and_its_gradient_are_enclosed(lk):
    """Interval Newton's foot point (sig = s1 - s0) and its implicit-function gradient contain the
    float foot point of every sampled (qx, qy, s0) of each box, and its finite-difference slopes."""
    env, ad = lk
    phys = lkp.LaneKeepingPhysics.from_env(env, ad)
    rng = np.random.default_rng(21)
    n = 150
    s0 = rng.uniform(0.0, 300.0, n)
    sig, lat = rng.uniform(0.5, 1.1, n), rng.uniform(-4.3, 4.3, n)
    s1 = s0 + sig
    h = np.arctan(phys.dy(s1))  # a point at offset lat from c(s1), relative to c(s0)
    qx = sig - lat * np.sin(h)
    qy = phys.y(s1) - phys.y(s0) + lat * np.cos(h)
    w = np.c_[rng.uniform(0.01, 0.3, (n, 2)), rng.uniform(0.01, 0.5, n)]
    mid = np.c_[qx, qy, s0]
    lo, hi = mid - w, mid + w
    Qx, Qy, S0 = iv.variables(lo, hi)
    S = phys.foot(Qx, Qy, S0)
    for k in range(n):
        t = rng.uniform(lo[k], hi[k], (400, 3))
        f = phys.foot(*t.T)
        assert np.all(f >= S.lo[k]) and np.all(f <= S.hi[k]), k
        for j in range(3):
            d = np.zeros(3)
            d[j] = 1e-6
            c = rng.uniform(lo[k] + 1e-6, hi[k] - 1e-6, (50, 3))
            slope = (phys.foot(*(c + d).T) - phys.foot(*(c - d).T)) / 2e-6
            assert np.all(slope >= S.glo[k, j] - 1e-6) and np.all(slope <= S.ghi[k, j] + 1e-6), (k, j)


def test_the_sliced_proof_resumes_from_intact_records_only(lk, monkeypatch, tmp_path):
    """``compute_proven_box`` over a small corner of the domain, cut into slices: every slice is
    recorded as it finishes; a rerun takes intact records instead of proving again, gives the same
    certificate, and proves again exactly the slice whose record was corrupted. The bound holds
    for dense samples of the corner."""
    env, ad = lk
    lo, hi = lkp.proof_domain(env, ad)
    sub_lo, sub_hi = np.r_[0.8 * hi[:5], 40.0], np.r_[hi[:5], 41.5]
    sub_lo[2], sub_hi[2] = lo[2], 0.8 * lo[2]
    monkeypatch.setattr(lkp, "proof_domain", lambda env, adapter: (sub_lo.copy(), sub_hi.copy()))
    monkeypatch.setattr(lkp, "SLICE", 0.5)
    resume = tmp_path / "resume.jsonl"
    seen = []
    cert = lkp.compute_proven_box(env, ad, resume=resume, progress=lambda *a: seen.append(a))
    assert cert.converged and [s[:2] for s in seen] == [(1, 3), (2, 3), (3, 3)]
    assert len(resume.read_text().splitlines()) == 3
    phys = replace(lkp.LaneKeepingPhysics.from_env(env, ad), A=cert.A, B=cert.B, E=cert.E)
    z = np.r_[np.random.default_rng(3).uniform(sub_lo, sub_hi, (50_000, 6)), box_vertices(sub_lo, sub_hi)]
    d = np.abs(np.array(phys.residual(*z.T))).max(axis=1)
    assert np.all(d <= cert.bound) and np.all(cert.attained <= cert.bound)

    real = lkp._prove_slice
    proved = []
    monkeypatch.setattr(lkp, "_prove_slice", lambda task: proved.append(task[1][5]) or real(task))
    again = lkp.compute_proven_box(env, ad, resume=resume)
    assert proved == [] and np.array_equal(again.bound, cert.bound) and again.boxes == cert.boxes
    lines = resume.read_text().splitlines()
    lines[1] = lines[1].replace('"converged": true', '"converged": false')  # tampered: checksum fails
    resume.write_text("\n".join(lines) + "\n")
    again = lkp.compute_proven_box(env, ad, resume=resume)
    assert len(proved) == 1 and np.array_equal(again.bound, cert.bound) and again.converged


# ---------------------------------------------------------------- the shipped certificate (the default D)
def test_the_default_configuration_ships_a_converged_certificate(lk, monkeypatch, tmp_path, shipped_only):
    """The default adapter's certificate is shipped (never computed here: a changed input key
    fails this test until ``python scripts/prove_boxes.py`` is rerun), passes its re-check, and
    its bound is within the proof's tolerance of a residual it attains."""
    env, ad = lk
    monkeypatch.setenv("RSCA_GYM_CACHE", str(tmp_path))  # no user cache: the shipped one or a failure
    with pytest.raises(RuntimeError, match="not bound"):
        HighwayLaneKeepingAdapter().certificate(env, progress=False)  # refused, never rebuilt
    cert = ad.certificate(env, progress=False)  # the fixture's default adapter, bound by on_reset
    assert cert.converged and np.all(np.isfinite(cert.bound))
    assert np.all(cert.bound >= cert.attained)
    proof = cert.bound - lkp.IMPLEMENTATION_ALLOWANCE
    assert np.all(proof <= (1 + lkp.REL_TOL) * cert.attained * (1 + 1e-9)), proof / cert.attained


def _env_residuals(env, ad, cert, pts):
    """|x_{k+1} - (A x + B u + E psi)| of highway-env's own step (a private copy of the env) from
    each (x, u, s0) of ``pts`` ((k, 6)), for the certificate's model."""
    import copy

    sim = copy.deepcopy(env.unwrapped)
    lane, veh = sim.lane, sim.vehicle
    table = ad.lane_table(sim)
    out = []
    for z in pts:
        x, u, s0 = z[:4], z[4], z[5]
        h, c = float(lane.heading_at(s0)), lane.position(s0, 0.0)
        veh.position = np.array([c[0] - x[0] * math.sin(h), c[1] + x[0] * math.cos(h)])
        veh.heading = h + x[2]
        veh.lateral_speed = (x[1] - veh.speed * math.sin(x[2])) / math.cos(x[2])
        veh.yaw_rate = x[3] + veh.speed * table.curvature(s0)
        xs, s_code = ad.state(sim), ad._foot_point(sim)[0]
        psi = float(table.preview(s_code, float(veh.speed), ad.policy_period(sim), 1)[0])
        sim.step(ad.to_action(np.array([u])))
        out.append(np.abs(ad.state(sim) - (cert.A @ xs + cert.B[:, 0] * u + cert.E[:, 0] * psi)))
    return np.array(out)


def test_no_residual_of_highway_envs_step_exceeds_the_proven_D(lk, shipped_only):
    """Attacker's points on highway-env's own step: the domain's vertices in (x, u) at fresh random
    places on the lane, points around each component's maximiser (the certificate's own argmax,
    jittered), and uniform points: no residual exceeds the proven bound, and the maximiser's
    neighbourhood comes close to it (the bound is not loose)."""
    env, ad = lk
    cert = ad.certificate(env, progress=False)
    lo, hi = lkp.proof_domain(env, ad)
    rng = np.random.default_rng(2027)
    corners = box_vertices(lo[:5], hi[:5])
    pts = [np.c_[corners[rng.integers(0, 32, 150)], rng.uniform(lo[5], hi[5], 150)]]
    for j in range(4):
        jit = rng.normal(0.0, 0.01, (60, 6)) * (hi - lo)
        pts.append(np.clip(cert.argmax[j] + jit, lo, hi))
    pts.append(rng.uniform(lo, hi, (150, 6)))
    d = _env_residuals(env, ad, cert, np.concatenate(pts))
    assert np.all(d <= cert.bound), (d.max(axis=0), cert.bound)
    assert np.all(d.max(axis=0) >= cert.bound / (1 + lkp.REL_TOL) / 1.25), (d.max(axis=0), cert.bound)


def test_the_exploration_never_exceeds_the_proven_D(lk, shipped_only):
    """The sampled estimates (the adapter's exploration driver and ``CornerExploration``, fresh
    seeds, no margin) against the default's proven D: every component below it; printed beside it
    by ``scripts/prove_boxes.py``."""
    from rsca_gym.adapters.highway import estimate_disturbance_box
    from rsca_gym.adapters.highway.lane_keeping_exploration import CornerExploration

    env, ad = lk
    cert = ad.certificate(env, progress=False)
    sampled = estimate_disturbance_box(gym.make("lane-keeping-v0"), ad, episodes=5, seed=4242, margin=1.0)
    assert np.all(sampled.ub <= cert.bound), (sampled.ub, cert.bound)
    assert np.all(sampled.ub >= cert.bound / 2.0)  # and the proof is not loose against it
    # the attacker's driver: the corners of X where the bound's maxima lie
    explore = gym.make("lane-keeping-v0")
    corner = CornerExploration(ad, explore, seed=4343)
    cornered = estimate_disturbance_box(explore, ad, policy=corner, episodes=10, seed=4343, margin=1.0)
    assert np.all(cornered.ub <= cert.bound), (cornered.ub, cert.bound)
    assert np.all(cornered.ub >= cert.bound / 2.0)
