import math
import time

import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym.design import DesignEnvelopeError, RSCADesign
from rsca_gym.sets import Box, Zonotope, check_rpi
from rsca_gym.sets._lp import use_lp_backend

LEVELS = (1e-2, 1e-3, 1e-4)
SPEEDS = (5.0, 12.0, 20.0)


def _D_tilde(des: RSCADesign) -> Zonotope:
    lo, hi = des.psi_bound
    E = des.model.E
    return Zonotope.from_box(des.D).minkowski_sum(Zonotope(E[:, 0] * 0.5 * (lo + hi), E * 0.5 * (hi - lo)))


@pytest.mark.parametrize("vx", SPEEDS)
@pytest.mark.parametrize("d", LEVELS)
def test_tube_invariance_by_lp(designs, vx, d):
    """A_K Z ⊕ D ⊕ A_K D ⊆ Z, certified facet by facet with HiGHS (not the design's LP backend)."""
    des = designs[(vx, d)]
    A_K = des.A_K
    W = Zonotope.from_box(des.D).minkowski_sum(Zonotope.from_box(des.D).linear_map(A_K))
    with use_lp_backend("highs"):
        assert check_rpi(A_K, des.Z, W) <= 1e-12
        # also the one-step property of the Proposition: A_K Z ⊕ D ⊆ Z
        assert check_rpi(A_K, des.Z, des.D) <= 1e-12
    assert des.Z.n_constraints <= 100
    assert des.Z.contains(np.zeros(4))


@pytest.mark.parametrize("vx", SPEEDS)
def test_tube_invariance_monte_carlo_vertex_disturbances(designs, vx):
    des = designs[(vx, 1e-2)]
    rng = np.random.default_rng(int(vx))
    A_K = des.A_K
    lb, ub = des.Z.bounding_box()
    e = rng.uniform(lb, ub, size=(20000, 4))
    e = e[des.Z.contains(e)][:2000]
    assert len(e) > 100
    dbar = des.D.ub
    for _ in range(30):  # 30 steps of the two-step error e+ = A_K e + d_k + A_K d_{k-1}
        d1 = rng.choice([-1.0, 1.0], size=e.shape) * dbar
        d0 = rng.choice([-1.0, 1.0], size=e.shape) * dbar
        e = e @ A_K.T + d1 + d0 @ A_K.T
        assert np.all(des.Z.contains(e, tol=1e-12))


@pytest.mark.parametrize("vx", SPEEDS)
@pytest.mark.parametrize("d", LEVELS)
def test_terminal_sets(designs, vx, d):
    des = designs[(vx, d)]
    A_K = des.A_K
    Dt = _D_tilde(des)
    for side, T in des.terminal_sets.items():
        x_sr = des.safe_references[side]
        Omega = T.translate(-x_sr)
        with use_lp_backend("highs"):
            assert not T.is_empty(), side
            assert check_rpi(A_K, Omega, Dt) <= 1e-12, side  # RPI for every d~ in D ⊕ EΨ
            lb, ub = T.bounding_box()
            # inside X ⊖ Z
            assert np.all(lb >= des.X_tight.lb - 1e-9) and np.all(ub <= des.X_tight.ub + 1e-9)
            # K (x - x_sr) in (U ⊖ KZ) ⊖ KD
            su = Omega.support(np.vstack([des.K, -des.K]))
            assert su[0] <= des.U_supervisor.ub[0] + 1e-9 and -su[1] >= des.U_supervisor.lb[0] - 1e-9
        # on the correct side of the road, near the safe reference (the centre set: |e_y| <= eps/2)
        if side in ("centre", "upper-2m", "lower-2m"):
            c = {"centre": 0.0, "upper-2m": 2.0, "lower-2m": -2.0}[side]
            assert c - 0.25 - 1e-12 <= lb[0] < ub[0] <= c + 0.25 + 1e-12
        else:
            sign = 1 if side == "upper" else -1
            assert sign * lb[0] > 6.0 and sign * ub[0] > 6.0
        assert T.contains(x_sr)


def test_terminal_set_robust_to_curvature_simulation(designs):
    des = designs[(20.0, 1e-2)]
    rng = np.random.default_rng(3)
    T, x_sr = des.terminal_sets["upper"], des.safe_references["upper"]
    lb, ub = T.bounding_box()
    x = rng.uniform(lb, ub, size=(20000, 4))
    x = x[T.contains(x)][:500]
    A, B, E, K = des.model.A, des.model.B, des.model.E, des.K
    for _ in range(50):
        psi = rng.choice(des.psi_bound, size=(len(x), 1))
        d = rng.choice([-1.0, 1.0], size=x.shape) * des.D.ub
        u = (x - x_sr) @ K.T
        x = x @ A.T + u @ B.T + psi @ E.T + d
        assert np.all(T.contains(x, tol=1e-12))


def test_tightened_bounds_are_consistent(designs):
    des = designs[(12.0, 1e-2)]
    zb = des.Z_box
    np.testing.assert_allclose(des.X_tight.ub, des.X.ub - zb.ub)
    assert des.U_supervisor.ub[0] < des.U_controller.ub[0] < des.U.ub[0]
    assert des.K.shape == (1, 4) and des.P.shape == (4, 4)
    assert np.max(np.abs(np.linalg.eigvals(des.A_K))) < 1


def test_tube_scales_with_disturbance(designs):
    big, small = designs[(12.0, 1e-2)].Z_box, designs[(12.0, 1e-3)].Z_box
    np.testing.assert_allclose(big.ub, 10 * small.ub, rtol=1e-4)


def test_cache_roundtrip_and_speed(tmp_path, monkeypatch):
    monkeypatch.setenv("RSCA_GYM_CACHE", str(tmp_path))
    m = rg.lateral_error_model(9.0)
    d1 = rg.design_rsca(m, 1e-3)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    t = time.perf_counter()
    d2 = rg.design_rsca(m, 1e-3)
    assert time.perf_counter() - t < 1.0  # generous here; the benchmark measures the real number
    np.testing.assert_array_equal(d1.Z.H, d2.Z.H)
    np.testing.assert_array_equal(d1.terminal_sets["lower"].h, d2.terminal_sets["lower"].h)
    assert d2.psi_bound == d1.psi_bound
    # a different input is a different key
    rg.design_rsca(m, 2e-3)
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_any_box_disturbance():
    m = rg.lateral_error_model(10.0)
    des = rg.design_rsca(m, Box([-1e-3, -2e-3, 0.0, -1e-3], [2e-3, 1e-3, 1e-3, 1e-3]), cache=False)
    W = Zonotope.from_box(des.D).minkowski_sum(Zonotope.from_box(des.D).linear_map(des.A_K))
    with use_lp_backend("highs"):
        assert check_rpi(des.A_K, des.Z, W) <= 1e-12


def test_bad_inputs():
    m = rg.lateral_error_model(10.0)
    with pytest.raises(ValueError, match="spectral radius"):
        rg.design_rsca(m, 1e-3, K=np.zeros((1, 4)), cache=False)
    with pytest.raises(ValueError, match="contain the origin"):
        rg.design_rsca(m, Box([1e-3] * 4, [2e-3] * 4), cache=False)
    with pytest.raises(ValueError, match="finite"):
        rg.design_rsca(m, math.nan, cache=False)
    with pytest.raises(ValueError, match=">= 0"):
        rg.design_rsca(m, -1e-3, cache=False)
    with pytest.raises(ValueError, match="shape"):
        rg.design_rsca(m, 1e-3, K=np.zeros((2, 4)), cache=False)


def test_envelope_error_names_the_inputs():
    m = rg.lateral_error_model(20.0)
    with pytest.raises(DesignEnvelopeError, match=r"vx = 20.0 m/s.*0\.01.*curvature"):
        rg.design_rsca(m, 1e-2, curvature_bound=1 / 20, cache=False)


def test_summary_mentions_the_design(designs):
    s = designs[(12.0, 1e-2)].summary()
    assert "tube Z" in s and "terminal set 'upper'" in s and "deg" in s


@pytest.mark.parametrize("vx, d, kappa", [(20.0, 1e-2, 1 / 200), (10.0, 1e-2, 1 / 100)])
def test_curvature_feedforward_terminal_sets(vx, d, kappa):
    """Outside the paper's envelope, the terminal law K(x - x_sr) + F psi still gives RPI terminal sets."""
    m = rg.lateral_error_model(vx)
    with pytest.raises(DesignEnvelopeError):
        rg.design_rsca(m, d, curvature_bound=kappa, cache=False)
    des = rg.design_rsca(m, d, curvature_bound=kappa, curvature_feedforward=True, cache=False)
    lo, hi = des.psi_bound
    E_eff = des.model.E + des.model.B @ des.F
    Dt = Zonotope.from_box(des.D).minkowski_sum(Zonotope(E_eff[:, 0] * 0.5 * (lo + hi), E_eff * 0.5 * (hi - lo)))
    for side, T in des.terminal_sets.items():
        Omega = T.translate(-des.safe_references[side])
        with use_lp_backend("highs"):
            assert check_rpi(des.A_K, Omega, Dt) <= 1e-12
            su = Omega.support(np.vstack([des.K, -des.K]))
        f_psi = float(np.max(np.abs(des.F * np.array([lo, hi]))))
        assert su[0] + f_psi <= des.U_supervisor.ub[0] + 1e-9 and su[1] + f_psi <= -des.U_supervisor.lb[0] + 1e-9
    # closed loop of the terminal law with switching curvature and vertex noise stays inside
    rng = np.random.default_rng(0)
    T, x_sr = des.terminal_sets["lower"], des.safe_references["lower"]
    lb, ub = T.bounding_box()
    x = rng.uniform(lb, ub, size=(20000, 4))
    x = x[T.contains(x)][:300]
    A, B, E, K, F = des.model.A, des.model.B, des.model.E, des.K, des.F
    for _ in range(40):
        psi = rng.choice([lo, hi], size=(len(x), 1))
        u = (x - x_sr) @ K.T + psi @ F.T
        assert np.all(np.abs(u) <= des.U.ub[0])
        x = x @ A.T + u @ B.T + psi @ E.T + rng.choice([-1.0, 1.0], size=x.shape) * des.D.ub
        assert np.all(T.contains(x, tol=1e-12))
    # persisted through the cache format
    again = RSCADesign.from_bytes(des.to_bytes())
    np.testing.assert_array_equal(again.F, des.F)
    assert rg.design_rsca(m, d, cache=False).F is None
