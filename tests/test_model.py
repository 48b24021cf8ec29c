import math

import numpy as np
import pytest
from scipy.linalg import expm

import rsca_gym as rg
from rsca_gym.model import continuous_lateral_model


def _series_discretisation(Ac, Bc, Ec, ts, terms=60):
    """Independent construction: A = sum (Ac ts)^k / k!, [B E] = sum Ac^k ts^{k+1}/(k+1)! [Bc Ec]."""
    n = Ac.shape[0]
    A = np.zeros((n, n))
    Gamma = np.zeros((n, n))
    term = np.eye(n)
    for k in range(terms):
        A += term
        Gamma += term * ts / (k + 1)
        term = term @ Ac * ts / (k + 1)
    return A, Gamma @ Bc, Gamma @ Ec


@pytest.mark.parametrize("vx", [5.0, 10.0, 12.0, 20.0])
def test_exact_discretisation_matches_series(vx):
    m = rg.lateral_error_model(vx, ts=0.1)
    Ac, Bc, Ec = continuous_lateral_model(vx)
    A, B, E = _series_discretisation(Ac, Bc, Ec, 0.1)
    np.testing.assert_allclose(m.A, A, atol=1e-10, rtol=0)
    np.testing.assert_allclose(m.B, B, atol=1e-10, rtol=0)
    np.testing.assert_allclose(m.E, E, atol=1e-10, rtol=0)
    # Van Loan check of A itself
    np.testing.assert_allclose(m.A, expm(Ac * 0.1), atol=1e-12)


def test_coefficients_as_printed():
    p = rg.VehicleParams()
    vx = 10.0
    Ac, Bc, Ec = continuous_lateral_model(vx, p)
    assert Ac[1, 1] == pytest.approx(-(2 * 153e3 + 2 * 191e3) / (2500 * vx))
    assert Ac[1, 2] == pytest.approx((2 * 153e3 + 2 * 191e3) / 2500)
    assert Ac[1, 3] == pytest.approx((-2 * 153e3 * 1.3 + 2 * 191e3 * 1.7) / (2500 * vx))
    assert Ac[3, 1] == pytest.approx(-(2 * 153e3 * 1.3 - 2 * 191e3 * 1.7) / (5250 * vx))
    assert Ac[3, 2] == pytest.approx((2 * 153e3 * 1.3 - 2 * 191e3 * 1.7) / 5250)
    assert Ac[3, 3] == pytest.approx(-(2 * 153e3 * 1.3**2 + 2 * 191e3 * 1.7**2) / (5250 * vx))
    assert Ec[1, 0] == pytest.approx(-(2 * 153e3 * 1.3 - 2 * 191e3 * 1.7) / (2500 * vx) - vx)
    assert Ec[3, 0] == pytest.approx(-(2 * 153e3 * 1.3**2 + 2 * 191e3 * 1.7**2) / (5250 * vx))
    assert Bc[1, 0] == pytest.approx(2 * 153e3 / 2500)
    assert Bc[3, 0] == pytest.approx(2 * 153e3 * 1.3 / 5250)


def test_first_column_is_e1_so_shift_is_free():
    m = rg.lateral_error_model(12.0)
    np.testing.assert_array_equal(m.A[:, 0], [1.0, 0.0, 0.0, 0.0])
    x_sr = np.array([6.85, 0, 0, 0])
    np.testing.assert_allclose((m.A - np.eye(4)) @ x_sr, 0.0, atol=1e-15)


def test_shapes_and_immutability():
    m = rg.lateral_error_model(8.0)
    assert (m.A.shape, m.B.shape, m.E.shape, m.ts, m.vx) == ((4, 4), (4, 1), (4, 1), 0.1, 8.0)
    with pytest.raises(ValueError):
        m.A[0, 0] = 3.0


@pytest.mark.parametrize("bad", [0.0, -3.0, math.nan, math.inf])
def test_bad_speed(bad):
    with pytest.raises(ValueError, match="speed"):
        rg.lateral_error_model(bad)


def test_bad_params():
    with pytest.raises(ValueError, match="C_af"):
        rg.VehicleParams(C_af=math.nan)
    with pytest.raises(ValueError, match="ts"):
        rg.lateral_error_model(10.0, ts=0.0)
