"""The racetrack's proven disturbance box (issue 30): the residual function against highway-env at
5 and 15 Hz, the projection's candidates, the enclosures over boxes, the branch and bound over
cells, planted bugs, and the shipped certificates."""

import warnings
from dataclasses import replace

import gymnasium as gym
import highway_env  # noqa: F401  (registers racetrack-v0)
import numpy as np
import pytest

from rsca_gym import taylor
from rsca_gym.adapters.highway import HighwayRacetrackAdapter
from rsca_gym.adapters.highway import racetrack_proof as rtp
from rsca_gym.adapters.highway.racetrack_physics import RacetrackPhysics, _cell
from rsca_gym.bound import box_vertices, prove_max_abs
from rsca_gym.design import DesignEnvelopeError

TIGHT = (132.0, 138.0)  # m: the 17.2 m-radius curve, the track's tightest


@pytest.fixture(scope="module", params=[5, 15], ids=["5Hz", "15Hz"])
def setup(request):
    warnings.filterwarnings("ignore", message=".*is out of date.*")
    env = gym.make("racetrack-v0", config={"other_vehicles": 0, "policy_frequency": request.param})
    obs, info = env.reset(seed=0)
    ad = HighwayRacetrackAdapter()
    ad.on_reset(env, obs, info)
    lin = rtp._linear(env, ad)
    return env, ad, lin


def _boxes(lo, hi, rng, m, scale):
    c = rng.integers(lo.shape[0], size=m)
    w = (hi[c] - lo[c]) * scale
    a = lo[c] + rng.uniform(0, 1, (m, 5)) * (hi[c] - lo[c] - w)
    b = a + w
    a[:, 4] = b[:, 4] = lo[c, 4]
    return a, b


def test_the_residual_function_is_highway_envs_step(setup):
    """At random states of every kind of cell (spans, and fans within their triangles, read on
    either segment), the three outputs equal highway-env's step read by the adapter to 1e-9."""
    env, ad, lin = setup
    lo, hi = rtp.proof_domain(env, ad, lin)
    kinds = set((lo[:, 4] % 3).astype(int))
    assert kinds == {0, 1, 2}
    assert rtp.conformance(env, ad, lin, n=96, seed=3) <= rtp.CONFORMANCE_TOL


@pytest.mark.parametrize(
    "bug",
    ["heading first", "no steady cornering", "projection unclamped", "preview one pass"],
)
def test_a_planted_bug_in_the_residual_function_fails_the_conformance(setup, monkeypatch, bug):
    """A slip in the transcription (the heading updated before the position, a dropped term, the
    projection's clamp lost, the preview's second pass dropped) is caught before any proof."""
    env, ad, lin = setup
    if bug == "heading first":
        frames = lin.frames

        def before(self, e_y, ep, u, r, i, kind, orig=RacetrackPhysics._before):
            out = orig(self, e_y, ep, u, r, i, kind)
            # the position advanced with the heading after the frame's turn: shift by v dt sin(turn)
            turn = (self.v * self.dt / self.half_length) * np.sin(u + self.U1 * out["psi0"])
            out["qy"] = out["qy"] + frames * self.v * self.dt * turn
            return out

        monkeypatch.setattr(RacetrackPhysics, "_before", before)
    elif bug == "no steady cornering":
        lin = replace(lin, X1=0.0)
    elif bug == "projection unclamped":

        def project(self, qx, qy, i, orig=RacetrackPhysics._project):
            c, mode = orig(self, qx, qy, i)
            return c, np.zeros_like(mode)

        monkeypatch.setattr(RacetrackPhysics, "_project", project)
    else:

        def before(self, e_y, ep, u, r, i, kind, orig=RacetrackPhysics._before):
            out = orig(self, e_y, ep, u, r, i, kind)
            s = (r * (kind == 0) + self.seg[i] * (kind == 1)) + self.sv[i]
            pos2 = s + 2 * self.v * self.ts / (1.0 - self.kappa(s) * e_y)
            out["psi1"] = (self.H(pos2) - self.H(s + self.v * self.ts / (1.0 - self.kappa(s) * e_y))) / self.ts
            return out

        monkeypatch.setattr(RacetrackPhysics, "_before", before)
    assert rtp.conformance(env, ad, lin, n=64, seed=5) > 1e-6


def test_the_candidates_contain_the_projections_choice(setup):
    """For poses near vertices on both sides of the tightest curve (the inside's jumps, the
    outside's fans), the segment and clamp ``Track.project``'s rule picks lie among the
    candidates of a small box around the pose, and the box's enclosure holds the value."""
    env, ad, lin = setup
    X, U = ad.shield_boxes(env)
    lo, hi = lin.cells(*TIGHT, float(X.ub[0]), float(X.ub[1]), float(U.ub[0]))
    rng = np.random.default_rng(11)
    a, b = _boxes(lo, hi, rng, 3000, 1e-6)
    i, kind = _cell(a[:, 4])
    z = 0.5 * (a + b)
    pre = lin._before(*z[:, :4].T, i, kind)
    c_true, m_true = lin._project(pre["qx"], pre["qy"], i)
    V = taylor.variables(a, b)
    pre_t = lin._before(*V[:4], i, kind)
    c, mode, ok = lin._candidates(pre_t["qx"], pre_t["qy"], i)
    hit = np.any(ok & (c == c_true[:, None]) & (mode == m_true[:, None]), axis=1)
    assert hit.all(), np.nonzero(~hit)[0][:5]
    e_lo, e_hi, _, _ = taylor.enclose(lin.residual, a, b)
    d = np.array(lin.residual(*z.T)).T
    assert np.all((d >= e_lo) & (d <= e_hi))
    assert np.mean(ok.sum(axis=1) > 1) > 0.01  # the test reaches the jumps and fans


@pytest.mark.parametrize("scale", [0.3, 0.05, 0.002])
def test_the_enclosures_hold_every_sampled_residual(setup, scale):
    """Boxes of three sizes anywhere on the lap, in spans and fans: the residual at 24 uniform
    points and the 16 vertices of each box lies inside its Taylor enclosure."""
    env, ad, lin = setup
    lo, hi = rtp.proof_domain(env, ad, lin)
    rng = np.random.default_rng(int(scale * 1000))
    a, b = _boxes(lo, hi, rng, 1500, scale)
    e_lo, e_hi, _, _ = taylor.enclose(lin.residual, a, b)
    assert np.isfinite(e_hi).all()
    corners = box_vertices(np.zeros(4), np.ones(4))
    for k in range(40):
        t = rng.uniform(0, 1, (a.shape[0], 4)) if k < 24 else np.broadcast_to(corners[k - 24], (a.shape[0], 4))
        z = np.c_[a[:, :4] + t * (b[:, :4] - a[:, :4]), a[:, 4]]
        d = np.array(lin.residual(*z.T)).T
        assert np.all((d >= e_lo) & (d <= e_hi)), k


def test_the_branch_and_bound_over_cells_bounds_a_known_maximum():
    """Over a union of cells labelled by a point variable (never cut): max |label sin(x)| on
    x in [0, 1] (label 1) and [2, 3] (label 2) is 2 sin(2), proven within the tolerance."""

    def f(x, label):
        return [x.sin() * label.c if isinstance(x, taylor.Taylor2) else np.sin(x) * label]

    lo = np.array([[0.0, 1.0], [2.0, 2.0]])
    hi = np.array([[1.0, 1.0], [3.0, 2.0]])
    r = prove_max_abs(f, lo, hi, rel_tol=1e-3, form="taylor2")
    true = 2 * np.sin(2.0)
    assert r.converged and true <= r.upper[0] <= true * (1 + 1e-3) + 1e-12
    assert np.all(r.argmax[0, 1] in (1.0, 2.0))


def test_a_slice_proof_converges_and_bounds_its_samples(setup):
    """A 0.5 m slice of the tightest curve, proven from unknown (too wide) boxes down: converged,
    and no residual at 20,000 of its points exceeds the bound."""
    env, ad, lin = setup
    X, U = ad.shield_boxes(env)
    lo, hi = lin.cells(135.0, 135.5, float(X.ub[0]), float(X.ub[1]), float(U.ub[0]))
    # dw is ~0 on this arc: its boxes close against a value the lap attains elsewhere (the bound
    # stays a bound of this slice either way)
    r = rtp._prove_slice((lin, lo, hi, 0.1, 400_000, np.array([0.0, 0.0, 2e-3])))
    assert r.converged
    rng = np.random.default_rng(2)
    a, b = _boxes(lo, hi, rng, 20_000, 0.0)
    d = np.abs(np.array(lin.residual(*a.T))).T
    assert np.all(d <= r.upper)
    a, b = _boxes(lo, hi, rng, 2000, 1.0)  # the cells' vertices too
    d = np.abs(np.array(lin.residual(*a.T))).T
    assert np.all(d <= r.upper)


# ---------------------------------------------------------------- the shipped certificates
@pytest.fixture(scope="module")
def certified(request):
    out = {}
    for freq in (5, 15):
        env = gym.make("racetrack-v0", config={"other_vehicles": 0, "policy_frequency": freq})
        obs, info = env.reset(seed=0)
        ad = HighwayRacetrackAdapter("proven")
        ad.on_reset(env, obs, info)
        out[freq] = (env, ad)
    return out


@pytest.mark.parametrize("freq", [5, 15])
def test_the_default_configurations_ship_converged_certificates(certified, shipped_only, freq):
    """Loaded, re-checked and used without computing; the bound is within 10 % of values the
    residual attains in the domain, and the shipped measured D is below what is attained (the
    exploration never reached the corners of X x U where the residual is largest)."""
    env, ad = certified[freq]
    cert = ad.certificate(env, progress=False)
    assert cert.converged and cert.bound.shape == (3,)
    assert np.all(cert.bound >= cert.attained) and np.all(cert.bound <= 1.1 * cert.attained + 2e-9)
    from rsca_gym.adapters.highway.racetrack_fit import shipped_fit

    fit = shipped_fit(env, ad)  # made for these caps (another model: the measured D)
    assert np.all(rtp.disturbance_of(cert.attained, cert.E) > np.array(fit.D))


@pytest.mark.parametrize("freq", [5, 15])
def test_the_proven_D_leaves_no_design_and_the_refusal_names_the_envelope(certified, shipped_only, freq):
    """With the caps in force no tube design exists for the proven D: refused with the largest D
    of its shape that has one and the component that limits it."""
    env, ad = certified[freq]
    with pytest.raises(DesignEnvelopeError, match=r"largest D of its shape with a design|no D of its shape"):
        ad.design(env)


def test_an_unbound_adapter_has_no_certificate():
    env = gym.make("racetrack-v0", config={"other_vehicles": 0})
    with pytest.raises(RuntimeError, match="not bound"):
        HighwayRacetrackAdapter("proven").certificate(env)
    with pytest.raises(ValueError, match="proven"):
        HighwayRacetrackAdapter("sampled")


def test_highway_envs_step_exceeds_the_measured_D_at_a_corner_of_X_x_U():
    """The shipped (measured) D at 15 Hz is exceeded by highway-env's own step at a state in the
    shield's X x U: the road's edge with the heading error and slip at their caps (a corner the
    exploration never combines; the proof's search finds it): 2.3 x D in e_y. The monitor, not
    a theorem, watches the default racetrack shield."""
    import copy

    env = gym.make("racetrack-v0", config={"other_vehicles": 0, "policy_frequency": 15})
    obs, info = env.reset(seed=0)
    ad = HighwayRacetrackAdapter()
    ad.on_reset(env, obs, info)
    X, U = ad.shield_boxes(env)
    D, m = np.array(ad.fit_in_force(env).D), ad.model(env)
    sim = copy.deepcopy(env.unwrapped)
    a2 = HighwayRacetrackAdapter()
    a2.on_reset(sim, None, {})
    tr, veh = a2.track, sim.vehicle
    s = 0.5 * (tr.s[1372] + tr.s[1373])  # on the 17.2 m-radius curve
    e, ep, u = -float(X.ub[0]), float(X.ub[1]), float(U.ub[0])
    h = float(tr.heading_at(s))
    i = int(np.searchsorted(tr.s, s) - 1)
    ux, uy = tr._dir[i]
    veh.position = np.array([tr.x[i] + (s - tr.s[i]) * ux - e * uy, tr.y[i] + (s - tr.s[i]) * uy + e * ux])
    psi0 = float(tr.heading_rates(np.array([s]), np.array([e]), float(veh.speed), 1 / 15, 1)[0, 0])
    veh.heading = h + ep + a2._X_psi[1] * psi0
    x = a2.state(sim)
    assert np.allclose(x, [e, ep], atol=1e-9)
    w = a2.preview(sim, 1)[0]
    sim.step(a2.to_action(np.array([u])))
    d = a2.state(sim) - (m.A @ x + m.B[:, 0] * u + m.E[:, 0] * w)
    assert abs(d[0]) > 2.0 * D[0], (d, D)


class _Sticky:
    """Random slip held for 1-8 steps, at the caps half the time (unshielded): SB3 ``predict``."""

    def __init__(self, ad, env, seed):
        self.ad, self.env, self.rng, self.left, self.u = ad, env, np.random.default_rng(seed), 0, 0.0

    def predict(self, obs, deterministic=True):
        _, U = self.ad.shield_boxes(self.env)
        if self.left <= 0:
            cap = float(U.ub[0])
            self.u = float(self.rng.choice([-cap, cap]) if self.rng.random() < 0.5 else self.rng.uniform(-cap, cap))
            self.left = int(self.rng.integers(1, 9))
        self.left -= 1
        return self.ad.to_action(np.array([self.u])), None


@pytest.mark.parametrize("freq", [5, 15])
def test_no_sampled_residual_exceeds_the_proven_D(certified, shipped_only, freq):
    """The exploration driver and a sticky random one at the caps (fresh seeds, unshielded,
    steps that start inside X): every residual, against the step's own preview entry and the one
    anchored a step earlier (the backup step's), lies inside the proven D."""
    from rsca_gym.adapters.highway.common import collect_transitions

    env, ad = certified[freq]
    cert = ad.certificate(env, progress=False)
    D = rtp.disturbance_of(cert.bound, cert.E)
    m = ad.model(env)
    for policy in (None, _Sticky(ad, env, 7)):
        t = collect_transitions(env, ad, policy, episodes=2, seed=4321, max_steps=120)
        worst = np.max(np.abs(t.residuals(m)), axis=0)
        assert np.all(worst <= D), (freq, worst, D)


def test_the_design_envelope_finds_the_largest_D_and_its_limiting_component():
    """``refusals.design_envelope`` on a known feasibility region (a design iff D <= [0.3, 0.8]
    componentwise, for the proven D = [1, 1]): alpha 0.3 within the bisection's 1/128, and the
    first component limits it (the second could go to 0.8 with the first at alpha)."""
    from rsca_gym.refusals import design_envelope
    from rsca_gym.sets import EmptySetError

    limit = np.array([0.3, 0.8])

    def attempt(box):
        if np.any(box.ub > limit):
            raise EmptySetError("no design")
        return box

    alpha, per = design_envelope(attempt, np.array([1.0, 1.0]))
    assert 0.3 - 1 / 128 <= alpha <= 0.3
    assert per[0] <= 0.3 and 0.8 - 1 / 128 <= per[1] <= 0.8
    assert int(np.argmin(per)) == 0


def test_a_tampered_racetrack_certificate_is_rebuilt_not_trusted(certified, shipped_only, monkeypatch, tmp_path):
    """A cached racetrack certificate whose bound was lowered, or whose model was altered, fails
    its re-check (``check_stored``) and is rebuilt with one warning, never used; an intact one
    is loaded as it is."""
    env, ad = certified[15]
    cert = ad.certificate(env, progress=False)
    inputs, key = rtp.certificate_key(env, ad)
    monkeypatch.setenv("RSCA_GYM_CACHE", str(tmp_path))
    monkeypatch.setattr(rtp, "SHIPPED", tmp_path / "none")
    (tmp_path / "proofs").mkdir()
    path = tmp_path / "proofs" / f"racetrack_{key}.json"
    for tamper in ("bound", "model"):
        forged = rtp.ProvenBox(
            **{
                **cert.__dict__,
                "bound": cert.bound * (0.5 if tamper == "bound" else 1.0),
                "A": cert.A * (1.0 if tamper == "bound" else 1.02),
            }
        )
        with pytest.raises(rtp.ProofError):
            rtp.check_certificate(forged, env, ad)
        path.write_text(forged.to_json(inputs))
        monkeypatch.setattr(rtp, "compute_proven_box", lambda *a, **k: cert)
        with pytest.warns(UserWarning, match="not usable"):
            assert rtp.proven_box(env, ad, progress=False) is cert
    path.write_text(cert.to_json(inputs))
    monkeypatch.setattr(rtp, "compute_proven_box", lambda *a, **k: pytest.fail("recomputed an intact entry"))
    got = rtp.proven_box(env, ad, progress=False)
    assert np.array_equal(got.bound, cert.bound) and np.array_equal(got.A, cert.A)
