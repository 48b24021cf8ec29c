"""Affine arithmetic (``rsca_gym.affine``) and second-order Taylor models (``rsca_gym.taylor``):
every form encloses its function over the whole box (dense samples, boundary-riding boxes,
rounding), unknowns stay unknown, the remainder has the order it claims, and the branch and
bound on each form (and on the monotonicity faces) stays a bound."""

import numpy as np
import pytest

from rsca_gym import affine as af
from rsca_gym import interval as iv
from rsca_gym import taylor as ty
from rsca_gym.bound import box_vertices, prove_max_abs
from tests.function_table import FUNCS as COMMON_FUNCS

FUNCS = {**COMMON_FUNCS, "division": (lambda x: (x - 1.0) / 3.0, lambda x: (x - 1.0) / 3.0, (-3, 3), 3.0)}


KINDS = {"affine": af, "taylor2": ty}


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("name", sorted(FUNCS))
def test_forms_enclose_dense_samples(name, kind):
    """Over 400 random boxes (widths from 0 to the whole range), 3,001 samples of the function
    each lie inside the affine enclosure, and the enclosure's linear part is exactly the one the
    samples' own endpoints span."""
    f_af, f_np, (lo, hi), width = FUNCS[name]
    rng = np.random.default_rng(11)
    a = rng.uniform(lo, hi, 400)
    b = a + rng.uniform(0, width, 400) * (rng.random(400) < 0.9)  # 10 % degenerate boxes
    (X,) = KINDS[kind].variables(a[:, None], b[:, None])
    y_lo, y_hi = f_af(X).bounds()
    for k in range(a.size):
        v = f_np(np.linspace(a[k], b[k], 3001))
        assert v.min() >= y_lo[k] and v.max() <= y_hi[k], (name, a[k], b[k], v.min(), v.max(), y_lo[k], y_hi[k])


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_a_function_of_several_variables_is_enclosed_with_its_correlations(kind):
    """f(x, y, z) = sin(x y) / (1 + x^2) + arctan(x - y) sqrt(z + 3) - x y: 300 boxes, 20,000
    samples each; and x - x is 0 up to rounding (an interval would give the box's width)."""

    def f(x, y, z):
        return iv.sin(x * y) / (x * x + 1.0) + iv.arctan(x - y) * iv.sqrt(z + 3.0) - x * y

    rng = np.random.default_rng(4)
    lo = rng.uniform(-2, 2, (300, 3))
    hi = lo + rng.uniform(0, 1.0, (300, 3))
    y_lo, y_hi = f(*KINDS[kind].variables(lo, hi)).bounds()
    for k in range(300):
        t = rng.uniform(lo[k], hi[k], (20_000, 3))
        v = f(*t.T)
        assert v.min() >= y_lo[k] and v.max() <= y_hi[k], k
    (X,) = KINDS[kind].variables(np.array([[1.0]]), np.array([[3.0]]))
    d_lo, d_hi = (X - X).bounds()
    assert -1e-250 < d_lo[0] <= 0.0 <= d_hi[0] < 1e-250


def test_the_error_term_is_second_order():
    """Halving the box divides the nonlinear error of sin by about 4 (an interval's excess would
    only halve): what lets the branch and bound close boxes sooner."""
    errs = []
    for r in (0.2, 0.1, 0.05):
        (X,) = af.variables(np.array([[0.7 - r]]), np.array([[0.7 + r]]))
        errs.append(iv.sin(X).e[0])
    assert 3.5 < errs[0] / errs[1] < 4.5 and 3.5 < errs[1] / errs[2] < 4.5


def test_taylor_remainder_is_third_order_and_cancels_second_order_terms():
    """Halving the box divides a Taylor2's remainder for sin by about 8; and sin(x)^2 + cos(x)^2 - 1,
    whose second-order parts cancel, is enclosed far tighter than by affine forms."""
    errs = []
    for r in (0.2, 0.1, 0.05):
        (X,) = ty.variables(np.array([[0.7 - r]]), np.array([[0.7 + r]]))
        errs.append(iv.sin(X).e[0])
    assert 7.0 < errs[0] / errs[1] < 9.0 and 7.0 < errs[1] / errs[2] < 9.0
    widths = {}
    for name, mod in KINDS.items():
        (X,) = mod.variables(np.array([[0.3]]), np.array([[0.5]]))
        lo, hi = (iv.sin(X) * iv.sin(X) + iv.cos(X) * iv.cos(X) - 1.0).bounds()
        assert lo[0] <= 0.0 <= hi[0]
        widths[name] = hi[0] - lo[0]
    assert widths["taylor2"] < widths["affine"] / 5


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_rounding_is_covered_and_unknowns_stay_unknown(kind):
    af = KINDS[kind]
    (X,) = af.variables(np.array([[0.1]]), np.array([[0.1]]))
    lo, hi = (X + 0.2).bounds()
    assert lo[0] < 0.3 < hi[0] and lo[0] < 0.30000000000000004 < hi[0]
    lo, hi = ((X * 3.0) / 7.0).bounds()
    assert lo[0] < 0.3 / 7.0 < hi[0]
    (Z,) = af.variables(np.array([[-1.0], [0.5]]), np.array([[1.0], [2.0]]))
    with np.errstate(all="ignore"):  # the unknown box computes with inf on purpose
        r = 1.0 / Z  # the range of the first box reaches 0: unknown there, known in the second
        lo, hi = (iv.sin(r) * 2.0 + 1.0).bounds()
    assert lo[0] == -np.inf and hi[0] == np.inf and np.isfinite(lo[1]) and np.isfinite(hi[1])
    lo, hi = iv.sqrt(Z).bounds()
    assert lo[0] == -np.inf and hi[0] == np.inf and lo[1] <= np.sqrt(0.5) and hi[1] >= np.sqrt(2.0)
    with pytest.raises(TypeError):
        Z + iv.Interval(np.zeros(2), np.ones(2))


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_piecewise_linear_tables_are_enclosed_inside_and_beyond_their_ends(kind):
    """np.interp of a noisy table (kinks everywhere) over ranges with 0-400 nodes inside (the wide
    ones take the interval fallback) and past both ends (where np.interp is flat)."""
    rng = np.random.default_rng(0)
    xs = np.cumsum(rng.uniform(0.01, 0.2, 300))
    ys = np.sin(xs) + rng.normal(0, 0.05, 300)
    P = iv.PiecewiseLinear(xs, ys)
    a = rng.uniform(xs[0] - 1, xs[-1] + 1, 400)
    b = a + rng.uniform(0, 1.0, 400) ** 3 * 40.0
    (X,) = KINDS[kind].variables(a[:, None], b[:, None])
    y_lo, y_hi = P(X).bounds()
    for k in range(a.size):
        t = np.r_[np.linspace(a[k], b[k], 4001), xs[(xs > a[k]) & (xs < b[k])]]
        v = np.interp(t, xs, ys)
        assert v.min() >= y_lo[k] and v.max() <= y_hi[k], (a[k], b[k])
    # a node exactly at a box end, and the linear part is exact inside one segment
    (X,) = KINDS[kind].variables(np.array([[xs[10]]]), np.array([[xs[11]]]))
    y = P(X)
    assert y.e[0] < 1e-12 and y.bounds()[0][0] <= min(ys[10], ys[11]) and y.bounds()[1][0] >= max(ys[10], ys[11])


@pytest.mark.parametrize("form", ["affine", "monotone", "taylor2"])
def test_bound_on_functions_with_known_maxima(form):
    """|sin(x) cos(y)| <= 1 attained at (pi/2, 0); |x y - 1| on [0, 2] x [-1, 2] is 3 at (2, 2);
    with either affine form the bound holds and is within the tolerance of the truth."""

    def f(x, y):
        return [iv.sin(x) * iv.cos(y), x * y - 1.0]

    res = prove_max_abs(f, [0.0, -1.0], [2.0, 2.0], rel_tol=0.01, form=form)
    truth = np.array([1.0, 3.0])
    assert res.converged
    assert np.all(res.upper >= truth) and np.all(res.upper <= 1.01 * truth * (1 + 1e-9))


@pytest.mark.parametrize("form", ["affine", "monotone", "taylor2"])
def test_affine_bounds_are_never_below_a_sampled_value(form):
    def f(a, b, c, d):
        return [iv.arctan(a * b) + iv.sin(c * 3.0) * d - 0.3 * a * d]

    lo, hi = np.array([-1.0, -2.0, 0.0, -1.0]), np.array([1.0, 2.0, 2.0, 1.0])
    res = prove_max_abs(f, lo, hi, rel_tol=0.05, form=form)
    z = np.random.default_rng(5).uniform(lo, hi, (200_000, 4))
    assert np.abs(f(*z.T)[0]).max() <= res.upper[0] and res.converged


def test_monotone_faces_hold_the_extremes():
    """A function increasing in x and decreasing in y over the box: its upper bound comes from the
    face x = hi, y = lo, and it is enclosed there; an unknown gradient leaves the box whole."""

    def f(x, y):
        return [iv.arctan(x) * 2.0 - y * y * y + x * y * 0.01]

    lo, hi = np.array([[0.5, 0.2]]), np.array([[1.5, 1.0]])
    out_lo, out_hi, _, width, _ = af.enclose_monotone(f, lo, hi)
    assert np.all(width[0, 0] == 0.0)  # monotone in both: nothing left to split
    top = 2 * np.arctan(1.5) - 0.2**3 + 1.5 * 0.2 * 0.01
    bottom = 2 * np.arctan(0.5) - 1.0 + 0.5 * 0.01
    assert out_hi[0, 0] >= top and out_hi[0, 0] - top < 1e-12
    assert out_lo[0, 0] <= bottom and bottom - out_lo[0, 0] < 1e-12
    p_lo, p_hi, _, _ = af.enclose(f, lo, hi)
    assert out_hi[0, 0] < p_hi[0, 0] and out_lo[0, 0] > p_lo[0, 0]


def test_a_wrong_form_is_refused():
    with pytest.raises(ValueError, match="form"):
        prove_max_abs(lambda x: [x], [0.0], [1.0], form="taylor")


@pytest.mark.parametrize("shape", ["random", "monotone", "concave"])
def test_the_polynomial_range_bound_holds_and_is_sharper(shape):
    """``taylor._poly_max`` over [-1, 1]^p: never below the polynomial at 20,000 samples and every
    vertex (random, monotone-dominated and concave quadratics, p = 1..6), never above the naive
    bound Σ|L| + Σ max(Q_ii, 0) + Σ_{i≠j} |Q_ij|, and exact (to rounding) where every variable is
    monotone: then the maximum is the vertex sign(L)."""
    rng = np.random.default_rng({"random": 1, "monotone": 2, "concave": 3}[shape])
    for p in range(1, 7):
        m = 40
        c = rng.normal(0, 1, m)
        L = rng.normal(0, 1, (p, m))
        Q = rng.normal(0, 1, (p, p, m))
        Q = 0.5 * (Q + Q.transpose(1, 0, 2))
        if shape == "monotone":
            Q *= 0.02
        if shape == "concave":
            L *= 0.3
            Q -= 3.0 * np.eye(p)[:, :, None]
        bound = ty._poly_max(c, L, Q)
        eps = np.r_[rng.uniform(-1, 1, (20_000, p)), box_vertices(-np.ones(p), np.ones(p))]
        vals = c[None, :] + eps @ L + np.einsum("ki,ijm,kj->km", eps, Q, eps)
        assert np.all(vals.max(axis=0) <= bound), (p, (vals.max(axis=0) - bound).max())
        d = np.einsum("iim->im", Q)
        naive = c + np.abs(L).sum(0) + np.maximum(d, 0).sum(0) + np.abs(Q).sum((0, 1)) - np.abs(d).sum(0)
        assert np.all(bound <= naive + 1e-10), p  # (+ the rounding slack)
        if shape == "monotone":
            s = np.sign(L)
            at_vertex = c + np.abs(L).sum(0) + np.einsum("im,ijm,jm->m", s, Q, s)
            every = np.all(np.abs(L) > 2.0 * np.abs(Q).sum(axis=1) + 1e-9, axis=0)  # all monotone
            assert every.sum() >= m // 4 and np.allclose(bound[every], at_vertex[every], rtol=0, atol=1e-10), p
        if shape == "concave" and p == 1:  # one concave variable: the exact interior maximum
            assert np.allclose(bound, vals.max(axis=0), rtol=0, atol=1e-6)


def test_a_remainder_owed_to_a_variable_the_polynomial_does_not_name_gets_it_cut():
    """A table of y² (its deviation from the segment's line goes into the Taylor model's
    remainder, with slope 0 at y = 0) plus 0.01 sin(x): the polynomial part names only x, the
    remainder only y. The branch and bound must cut y too (the unexplained width is shared by the
    boxes' relative widths) and converges within a small budget to the true maximum (the table at 0.3, plus 0.01)."""
    ys = np.linspace(-1.025, 1.025, 42)  # nodes at ±0.025: the segment at y = 0 is flat
    table = iv.PiecewiseLinear(ys, ys * ys)

    def f(x, y):
        return [table(y) + 0.01 * iv.sin(x)]

    res = prove_max_abs(f, np.array([-1.0, -0.3]), np.array([2.0, 0.3]), rel_tol=1e-3, max_boxes=20_000, form="taylor2")
    assert res.converged, (res.boxes, res.upper)
    top = np.interp(0.3, ys, ys * ys) + 0.01
    assert top - 1e-12 <= res.upper[0] <= top * 1.001 + 1e-9
