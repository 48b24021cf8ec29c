import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rsca_gym.sets import Box, EmptySetError, HPolytope, Zonotope, check_rpi, max_rpi, mrpi_box_bound
from rsca_gym.sets._lp import use_lp_backend


def square(r=1.0):
    return Box.symmetric(r, 2).to_hpolytope()


def triangle():
    # vertices (0,0), (2,0), (0,1): x >= 0, y >= 0, x/2 + y <= 1
    return HPolytope([[-1, 0], [0, -1], [0.5, 1]], [0, 0, 1])


@pytest.mark.parametrize("backend", ["highs", "auto"])
def test_support_triangle_by_hand(backend):
    T = triangle()
    with use_lp_backend(backend):
        s = T.support(np.array([[1, 0], [0, 1], [1, 1], [-1, -1], [1, 2]]))
    np.testing.assert_allclose(s, [2, 1, 2, 0, 2], atol=1e-9)


def test_membership_with_tolerance():
    T = triangle()
    assert T.contains([0.5, 0.5])
    assert not T.contains([1.5, 0.5])
    assert T.contains([1.0, 0.5 + 1e-10], tol=1e-9)
    assert not T.contains([1.0, 0.5 + 1e-6], tol=1e-9)
    np.testing.assert_array_equal(T.contains(np.array([[0, 0], [3, 3]])), [True, False])


def test_box_and_zonotope_support_closed_form_vs_lp():
    rng = np.random.default_rng(0)
    B = Box([-1, -2, 0], [3, 1, 0.5])
    C = rng.normal(size=(50, 3))
    with use_lp_backend("highs"):
        np.testing.assert_allclose(B.support(C), B.to_hpolytope().support(C), atol=1e-9)
    Zn = Zonotope([0.1, 0.0], [[1, 0, 1], [0, 1, 1]])  # hexagon with vertices (±2,±1),(0,±1),(±1,...)
    # by hand: support in (1,0) is 0.1 + 1 + 1; in (0,1): 0 + 1 + 1; in (1,-1): 0.1 + 1 + 1 + 0
    np.testing.assert_allclose(Zn.support(np.array([[1, 0], [0, 1], [1, -1]])), [2.1, 2, 2.1])


def test_pontryagin_difference_by_hand():
    P = square(2.0)
    S = Box.symmetric(0.5, 2)
    R = P.pontryagin_difference(S)
    lb, ub = R.bounding_box()
    np.testing.assert_allclose(ub, [1.5, 1.5], atol=1e-9)
    np.testing.assert_allclose(lb, [-1.5, -1.5], atol=1e-9)
    # box ⊖ zonotope: closed form
    Bd = Box.symmetric(2.0, 2).pontryagin_difference(Zonotope([0, 0], [[0.5], [0.5]]))
    np.testing.assert_allclose(Bd.ub, [1.5, 1.5])


def test_linear_map_and_translate():
    T = triangle()
    M = np.array([[2.0, 0.0], [1.0, 1.0]])
    TM = T.linear_map(M)
    for v in np.array([[0, 0], [2, 0], [0, 1]]):
        assert TM.contains(M @ v, tol=1e-9)
    assert not TM.contains(M @ np.array([1.5, 0.5]) + np.array([0.1, 0.1]))
    with pytest.raises(ValueError, match="invertible"):
        T.linear_map(np.array([[1.0, 1.0], [1.0, 1.0]]))
    assert T.translate([1, 1]).contains([3, 1])


def test_redundancy_removal_keeps_the_set():
    P = HPolytope(
        np.vstack([np.eye(2), -np.eye(2), [[1, 1]], [[1, 0]], [[0.5, 0.5]]]),
        [1, 1, 1, 1, 5, 2, 1.0],
    )
    R = P.remove_redundancy()
    assert R.n_constraints == 4
    rng = np.random.default_rng(1)
    pts = rng.uniform(-2, 2, size=(2000, 2))
    np.testing.assert_array_equal(P.contains(pts), R.contains(pts))


def test_empty_and_bounded():
    assert HPolytope([[1, 0], [-1, 0]], [-1, -1]).is_empty()
    assert not square().is_empty()
    assert square().is_bounded()
    assert not HPolytope([[1, 0], [0, 1]], [1, 1]).is_bounded()
    with pytest.raises(EmptySetError):
        Box([1, 0], [0, 1])
    with pytest.raises(EmptySetError):
        HPolytope([[0, 0]], [-1])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=2, max_size=2))
def test_support_is_max_over_vertices(d):
    d = np.array(d)
    verts = np.array([[0, 0], [2, 0], [0, 1]])
    with use_lp_backend("highs"):
        s = triangle().support(d[None, :])[0]
    # HiGHS solves to its 1e-7 feasibility tolerance: with d = [6e-8, -1] it answers 0 for 1.2e-7
    # (found by hypothesis); a wrong support is off by O(|d|), far above this
    assert s == pytest.approx(np.max(verts @ d), abs=1e-6)


def test_mrpi_box_bound_scalar_exact():
    # x+ = a x + w, |w| <= 1: mRPI = [-1/(1-a), 1/(1-a)]
    a = 0.5
    B = mrpi_box_bound(np.array([[a]]), Box.symmetric(1.0, 1))
    assert B.ub[0] == pytest.approx(2.0, rel=1e-5)
    assert B.ub[0] >= 2.0


def test_max_rpi_scalar_exact_and_certified():
    # x+ = 0.5 x + w, |w| <= 1, X = [-3, 3]: maximal RPI is {x: 0.5|x| + 1 <= 3} ∩ X = [-3, 3]
    A = np.array([[0.5]])
    O = max_rpi(A, Box.symmetric(3.0, 1).to_hpolytope(), Box.symmetric(1.0, 1))
    lb, ub = O.bounding_box()
    assert (lb[0], ub[0]) == pytest.approx((-3.0, 3.0))
    # a rotation-contraction in 2D: certificate by HiGHS
    th = 0.6
    A2 = 0.8 * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    W = Box.symmetric(0.1, 2)
    O2 = max_rpi(A2, square(1.0), W)
    with use_lp_backend("highs"):
        assert check_rpi(A2, O2, W) <= 1e-9
    # the one-step image of every vertex of the box W-shifted stays inside (Monte-Carlo)
    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, size=(4000, 2))
    x = x[O2.contains(x)]
    w = rng.choice([-0.1, 0.1], size=x.shape)
    assert np.all(O2.contains(x @ A2.T + w, tol=1e-9))
    with pytest.raises(EmptySetError):
        max_rpi(A2, square(0.05), W)
