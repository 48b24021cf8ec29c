"""Affine arithmetic with outward rounding, vectorised over many boxes (a first-order Taylor model).

An ``Affine`` holds, for ``m`` boxes at once, a function of the box's ``p`` variables as

    F(z) ∈ c + Σ_i a_i ε_i ± e,   ε_i = (z_i - mid_i) / rad_i ∈ [-1, 1],

``c`` (m,), ``a`` (p, m), ``e`` (m,) >= 0: for *every* z in the box, |F(z) - c - a·ε| <= e. Unlike
an interval with a gradient enclosure (``rsca_gym.interval``), the first-order terms of every
intermediate quantity stay exact and correlated, so a long chain (four RK4 stages, a foot point)
only accumulates second-order error: ``e`` shrinks with the square of the box, and the linear part
is bounded exactly. Every operation keeps the invariant:

- ``+ - *``: exact formulas for the linear parts; the product's quadratic part ``(a_x·ε + ξ_x)
  (a_y·ε + ξ_y)`` is enclosed with its diagonal ``Σ a_xi a_yi ε_i^2 ∈ [min(0, ·), max(0, ·)]``;
- ``sin, cos, arctan, sqrt, 1/x`` (``unary``): Taylor's theorem at the centre, ``φ(x) = φ(c) +
  φ'(c)(x - c) + φ''(ξ)(x - c)^2 / 2`` with φ'' enclosed over the whole range by interval
  arithmetic (so the remainder has its sign where φ'' has one);
- piecewise-linear tables (``interval.PiecewiseLinear``): the segment's line at the centre plus the
  exact extremes of the deviation, found at the ends and at every node in the range;
- rounding: every float result's error is bounded by ``ROUND`` times the magnitudes it was
  computed from (a few roundings of unit 2^-53 each) and added to ``e``; libm's sin, cos and
  arctan are trusted to ``interval.LIBM_ULPS`` ulps, as in ``interval``.

A result that cannot be enclosed (1/x over a range reaching 0, sqrt of a non-positive range, a
NaN) is *unknown*: ``e = inf``, which encloses anything.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from . import interval as iv
from .interval import Interval, PiecewiseLinear

__all__ = ["ROUND", "Affine", "enclose", "variables"]

ROUND = 2.0**-49  # relative bound of a few float roundings (unit 2^-53 each), with room
_TINY = 2.0**-1000  # an absolute floor far above the subnormal spacing
_INF = np.inf
_PL_NODES = 64  # a table lookup with more nodes in its range falls back to the interval enclosure


def _up(t: np.ndarray) -> np.ndarray:
    """A float above the real value of a short sum or product of non-negative floats ``t``."""
    return t * (1.0 + ROUND) + _TINY


class _Form:
    """What Affine and Taylor2 share: scalars checked against the boxes, and the operators that
    follow from ``+``, unary ``-``, ``*`` and ``reciprocal``."""

    __slots__ = ()
    c: np.ndarray

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def interval(self) -> Interval:
        return Interval(*self.bounds())

    def _scalar(self, other) -> np.ndarray | None:
        """None for another form of this kind; else ``other`` as floats of a scalar or (m,) shape."""
        if isinstance(other, type(self)):
            return None
        name = type(self).__name__
        if isinstance(other, Interval):
            raise TypeError(f"a {name} cannot be combined with an Interval; convert one of them")
        v = np.asarray(other, dtype=np.float64)
        if v.ndim and v.shape != self.c.shape:
            raise ValueError(f"cannot combine a {name} over {self.c.shape} boxes with an array {v.shape}")
        return v

    def __sub__(self, other):
        return self + (-other if isinstance(other, type(self)) else -np.asarray(other, np.float64))

    def __rsub__(self, other):
        return (-self) + other

    def __rtruediv__(self, other):
        return self.reciprocal() * other

    def square(self):
        return self * self


class Affine(_Form):
    """``c + a·ε ± e`` over ``m`` boxes (``c``, ``e``: (m,); ``a``: (p, m), one row per variable, so
    sums over the variables are row additions); see the module docstring."""

    __slots__ = ("a", "c", "e")
    __array_priority__ = 100  # numpy scalars and arrays defer to Affine's operators

    def __init__(self, c: np.ndarray, a: np.ndarray, e: np.ndarray) -> None:
        bad = ~np.isfinite(c + e + a.sum(axis=0))  # any NaN or inf anywhere makes this non-finite
        if bad.any():  # unknown: the whole line
            c, a, e = np.where(bad, 0.0, c), np.where(bad, 0.0, a), np.where(bad, _INF, e)
        self.c, self.a, self.e = c, a, e

    # ------------------------------------------------------------ construction and bounds
    @classmethod
    def constant(cls, v, like: Affine) -> Affine:
        """The float value(s) ``v`` (scalar or (m,)) as an exact Affine over ``like``'s boxes."""
        c = np.broadcast_to(np.asarray(v, np.float64), like.c.shape).copy()
        return cls(c, np.zeros_like(like.a), np.zeros_like(like.e))

    @property
    def radius(self) -> np.ndarray:
        """An upper bound of |F - c| over each box: Σ|a_i| + e."""
        return _up(np.abs(self.a).sum(axis=0) + self.e)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Outward-rounded enclosure ``(lo, hi)`` ((m,) each) of the function over each box."""
        r = self.radius
        return iv._down(self.c - r), iv._up(self.c + r)

    # ------------------------------------------------------------ arithmetic
    def __add__(self, other) -> Affine:
        k = self._scalar(other)
        if k is not None:
            c = self.c + k
            return Affine(c, self.a, _up(self.e + ROUND * np.abs(c)))
        c, a = self.c + other.c, self.a + other.a
        return Affine(c, a, _up(self.e + other.e + ROUND * (np.abs(c) + np.abs(a).sum(axis=0))))

    __radd__ = __add__

    def __neg__(self) -> Affine:
        return Affine(-self.c, -self.a, self.e)

    def __mul__(self, other) -> Affine:
        k = self._scalar(other)
        if k is not None:
            c, a = k * self.c, k * self.a
            err = np.abs(k) * self.e + ROUND * (np.abs(c) + np.abs(a).sum(axis=0))
            return Affine(c, a, _up(err))
        x, y = self, other
        t = x.a * y.a  # the diagonal of the quadratic part: Σ t_i ε_i^2 ∈ Σ t_i / 2 ± |t_i| / 2
        h = 0.5 * t.sum(axis=0)
        abs_t = np.abs(t).sum(axis=0)
        c0 = x.c * y.c
        c = c0 + h
        xa, ya = x.c * y.a, y.c * x.a
        a = xa + ya
        rx, ry = x.radius, y.radius
        quad = rx * ry - 0.5 * abs_t  # the rest of (a_x·ε + ξ_x)(a_y·ε + ξ_y) around h
        mags = np.abs(c0) + abs_t + np.abs(c) + (np.abs(xa) + np.abs(ya)).sum(axis=0)
        err = np.abs(x.c) * y.e + np.abs(y.c) * x.e + quad + ROUND * (mags + rx * ry)
        return Affine(c, a, _up(err))

    __rmul__ = __mul__

    def reciprocal(self) -> Affine:
        """1 / self; unknown where the range reaches 0."""
        lo, hi = self.bounds()
        ok = (lo > 0.0) | (hi < 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.where(ok, self.c, 1.0)
            x = Interval(np.where(ok, lo, 1.0), np.where(ok, hi, 1.0))
            d2 = 2.0 * x.reciprocal() * x.reciprocal() * x.reciprocal()  # 2 / x^3
            out = self._taylor(1.0 / c, -1.0 / (c * c), 4.0 * ROUND, d2)
        return Affine(out.c, out.a, np.where(ok, out.e, _INF))

    def __truediv__(self, other) -> Affine:
        if isinstance(other, Affine):
            return self * other.reciprocal()
        k = self._scalar(other)  # each quotient correctly rounded
        c, a = self.c / k, self.a / k
        err = self.e / np.abs(k) + ROUND * (np.abs(c) + np.abs(a).sum(axis=0))
        return Affine(c, a, _up(err))

    # ------------------------------------------------------------ elementary functions
    def _taylor(self, f0, d0, d_err: float, d2: Interval, f_err: np.ndarray | None = None) -> Affine:
        """φ(self) from φ(c) = ``f0`` (error ``f_err``, default 1 ulp), φ'(c) = ``d0`` (relative
        error ``d_err``) and an enclosure ``d2`` of φ'' over the whole range."""
        r = self.radius
        r2 = _up(r * r)
        q_lo, q_hi = np.minimum(d2.lo, 0.0), np.maximum(d2.hi, 0.0)
        rem_lo, rem_hi = 0.5 * q_lo * r2, 0.5 * q_hi * r2  # φ''(ξ)(x - c)^2 / 2, (x - c)^2 ∈ [0, r^2]
        shift = 0.5 * (rem_lo + rem_hi)
        rad = 0.5 * (rem_hi - rem_lo)
        c = f0 + shift
        a = d0 * self.a
        if f_err is None:
            f_err = np.spacing(np.abs(f0))
        err = (
            np.abs(d0) * self.e
            + d_err * np.abs(d0) * r
            + rad
            + f_err
            + ROUND * (np.abs(c) + np.abs(shift) + np.abs(a).sum(axis=0) + np.abs(rem_lo) + np.abs(rem_hi))
        )
        return Affine(c, a, _up(err))

    def sin(self) -> Affine:
        lo, hi = self.bounds()
        s_lo, s_hi = iv._sin_bounds(lo, hi)
        libm = iv.LIBM_ULPS * 2.0**-52
        f0 = np.sin(self.c)
        return self._taylor(f0, np.cos(self.c), libm, Interval(-s_hi, -s_lo), iv.LIBM_ULPS * np.spacing(np.abs(f0)))

    def cos(self) -> Affine:
        lo, hi = self.bounds()
        c_lo, c_hi = iv._cos_bounds(lo, hi)
        libm = iv.LIBM_ULPS * 2.0**-52
        f0 = np.cos(self.c)
        return self._taylor(f0, -np.sin(self.c), libm, Interval(-c_hi, -c_lo), iv.LIBM_ULPS * np.spacing(np.abs(f0)))

    def arctan(self) -> Affine:
        x = self.interval()
        q = (x.square() + 1.0).reciprocal()
        d2 = -2.0 * x * q * q  # -2 x / (1 + x^2)^2
        f0 = np.arctan(self.c)
        d0 = 1.0 / (1.0 + self.c * self.c)
        return self._taylor(f0, d0, 4.0 * ROUND, d2, iv.LIBM_ULPS * np.spacing(np.abs(f0)))

    def sqrt(self) -> Affine:
        """sqrt; unknown where the range reaches x <= 0."""
        lo, hi = self.bounds()
        ok = lo > 0.0
        lo_s, hi_s = np.where(ok, lo, 1.0), np.where(ok, hi, 1.0)
        c = np.where(ok, self.c, 1.0)
        x = Interval(lo_s, hi_s)
        root = iv.sqrt(x)
        d2 = -0.25 * (x * root).reciprocal()  # -x^(-3/2) / 4
        f0 = np.sqrt(c)
        out = self._taylor(f0, 0.5 / f0, 4.0 * ROUND, d2)
        return Affine(out.c, out.a, np.where(ok, out.e, _INF))

    def piecewise(self, fn: PiecewiseLinear) -> Affine:
        """``fn(self)`` for a piecewise-linear table: the line of the segment at the centre, plus
        the exact extremes of the deviation (``pl_deviation``); wide ranges take the interval
        enclosure, without correlation."""
        lo, hi = self.bounds()
        f0, slope, shift, half, pad, many = pl_deviation(fn, self.c, lo, hi)
        c = f0 + shift
        a = slope * self.a
        err = (
            np.abs(slope) * self.e
            + half
            + pad
            + ROUND * (np.abs(c) + np.abs(shift) + np.abs(a).sum(axis=0) + np.abs(slope) * self.radius)
        )
        out = Affine(c, a, _up(err))
        if np.any(many):
            mid, w = pl_fallback(fn, lo, hi)
            out = Affine(np.where(many, mid, out.c), np.where(many, 0.0, out.a), np.where(many, w, out.e))
        return out

    def __repr__(self) -> str:
        return f"Affine(m={self.c.shape[0]}, p={self.a.shape[1]})"


def pl_deviation(fn: PiecewiseLinear, c: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """The table ``fn`` over ``[lo, hi]`` against its segment's line at ``c`` ((m,) each):
    ``(f0, slope, shift, half, pad, many)`` with fn(t) - f0 - slope (t - c) ∈ shift ± half for
    every t in the range (the deviation is piecewise linear: its extremes lie at the ends and the
    nodes inside), ``pad`` the rounding of those evaluations, and ``many`` where more than
    ``_PL_NODES`` nodes lie inside (the caller's fallback)."""
    xs, ys, n = fn.xs, fn.ys, fn.xs.size
    f0 = np.interp(c, xs, ys)
    k = np.clip(np.searchsorted(xs, c, side="right") - 1, 0, n - 2)
    slope = (ys[k + 1] - ys[k]) / (xs[k + 1] - xs[k])
    slope = np.where((c < xs[0]) | (c >= xs[-1]), 0.0, slope)  # np.interp is flat outside

    def dev(t):  # fn(t) - f0 - slope (t - c), and a bound of its rounding
        v = np.interp(t, xs, ys)
        lin = slope * (t - c)
        return v - f0 - lin, ROUND * (np.abs(v) + np.abs(f0) + np.abs(lin) + np.abs(slope) * np.abs(t))

    d_lo, pad_lo = dev(lo)
    d_hi, pad_hi = dev(hi)
    dmin, dmax, pad = np.minimum(d_lo, d_hi), np.maximum(d_lo, d_hi), np.maximum(pad_lo, pad_hi)
    i0 = np.searchsorted(xs, lo, side="right")  # first node strictly above lo
    i1 = np.searchsorted(xs, hi, side="left")  # first node at or above hi
    count = i1 - i0
    many = count > _PL_NODES
    for j in range(int(min(np.max(count, initial=0), _PL_NODES))):
        inside = (j < count) & ~many
        d, pd = dev(xs[np.minimum(i0 + j, n - 1)])
        dmin, dmax = np.where(inside, np.minimum(dmin, d), dmin), np.where(inside, np.maximum(dmax, d), dmax)
        pad = np.where(inside, np.maximum(pad, pd), pad)
    pad = pad + 2.0 * fn._pad  # np.interp's own rounding, at f0 and at the point
    return f0, slope, 0.5 * (dmin + dmax), 0.5 * (dmax - dmin), pad, many


def pl_fallback(fn: PiecewiseLinear, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(mid, half)``: the interval enclosure of ``fn`` over ``[lo, hi]`` as a centre and a radius."""
    w = fn(Interval(lo, hi))
    mid = 0.5 * (w.lo + w.hi)
    return mid, _up(np.maximum(w.hi - mid, mid - w.lo))


def variables(lo: np.ndarray, hi: np.ndarray) -> list[Affine]:
    """The ``p`` coordinates of ``m`` boxes ``[lo, hi]`` ((m, p) each) as Affines ``mid + rad ε``
    whose range contains the box."""
    lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
    m, p = lo.shape
    mid = 0.5 * (lo + hi)
    rad = _up(np.maximum(hi - mid, mid - lo))
    out = []
    for i in range(p):
        a = np.zeros((p, m))
        a[i] = rad[:, i]
        out.append(Affine(mid[:, i].copy(), a, np.zeros(m)))
    return out


def enclose(f: Callable[..., list], lo: np.ndarray, hi: np.ndarray):
    """What ``interval.enclose`` gives, from affine forms: per box and output the enclosure
    ``(lo, hi)`` ((m, q) each), f at the centre ((m, q), a float evaluation), and for the split
    choice ``|a_ij| / rad_j`` ((m, q, p): the linear sensitivity, 1/m-scaled like a gradient)."""
    return enclose_forms(f, lo, hi, variables, lambda fx: np.abs(fx.a))


def enclose_forms(f: Callable[..., list], lo: np.ndarray, hi: np.ndarray, make_vars, share):
    """``f`` over the boxes ``[lo, hi]`` ((m, p) each) in the forms ``make_vars(lo, hi)`` gives:
    each output's bounds ``(lo, hi)`` ((m, q) each), f at the centres ((m, q), a float evaluation)
    and ``share(form).T / rad`` ((m, q, p): each variable's share of the width, scaled like a
    gradient for the split choice)."""
    lo, hi = np.atleast_2d(np.asarray(lo, float)), np.atleast_2d(np.asarray(hi, float))
    c = 0.5 * (lo + hi)
    with np.errstate(all="ignore"):  # unknown results (inf, NaN) are handled, not warned about
        over = f(*make_vars(lo, hi))
        at_c = f(*[c[:, i] for i in range(c.shape[1])])
    rad = np.maximum(0.5 * (hi - lo), 1e-300)
    out_lo, out_hi, centre, sens = [], [], [], []
    for fx, fc in zip(over, at_c, strict=True):
        b_lo, b_hi = fx.bounds()
        out_lo.append(b_lo)
        out_hi.append(b_hi)
        centre.append(np.asarray(fc, float))
        sens.append(share(fx).T / rad)
    return np.stack(out_lo, axis=1), np.stack(out_hi, axis=1), np.stack(centre, axis=1), np.stack(sens, axis=1)


def enclose_monotone(f: Callable[..., list], lo: np.ndarray, hi: np.ndarray):
    """``enclose`` sharpened by monotonicity: where the interval gradient enclosure of ``f_j``
    (``interval.variables``) has one sign in variable i over a box, ``f_j``'s largest value lies on
    the face at that sign's end and its smallest on the other, so each output's upper (lower)
    bound is the affine bound over its upper (lower) face: the box with every such variable
    fixed at its end (Lebourg's mean-value theorem, so tables' kinks are allowed). The last
    array is, per output and variable, the gradient enclosure's width (0 where monotone): what
    the split choice weighs (a width x gradient variation is what a cut reduces); then the largest
    |f_j| at the centres of output j's faces ((m, q)) and those points ((m, q, p))."""
    lo, hi = np.atleast_2d(np.asarray(lo, float)), np.atleast_2d(np.asarray(hi, float))
    m, p = lo.shape
    with np.errstate(all="ignore"):
        grads = f(*iv.variables(lo, hi, grad=True))
    q = len(grads)
    up_lo, up_hi = np.repeat(lo[None], q, 0), np.repeat(hi[None], q, 0)  # (q, m, p) upper faces
    dn_lo, dn_hi = up_lo.copy(), up_hi.copy()
    width = np.empty((m, q, p))
    for j, g in enumerate(grads):
        inc, dec = g.glo > 0.0, g.ghi < 0.0  # (m, p)
        up_lo[j] = np.where(inc, hi, up_lo[j])
        up_hi[j] = np.where(dec, lo, up_hi[j])
        dn_lo[j] = np.where(dec, hi, dn_lo[j])
        dn_hi[j] = np.where(inc, lo, dn_hi[j])
        width[:, j] = np.where(inc | dec, 0.0, np.nan_to_num(g.ghi - g.glo, nan=np.inf, posinf=np.inf))
    faces = np.concatenate(
        [np.c_[up_lo.reshape(-1, p), up_hi.reshape(-1, p)], np.c_[dn_lo.reshape(-1, p), dn_hi.reshape(-1, p)]]
    )
    uniq, back = np.unique(faces, axis=0, return_inverse=True)  # outputs often share a face
    u_lo, u_hi, _, _ = enclose(f, uniq[:, :p], uniq[:, p:])
    f_lo, f_hi = u_lo[back.ravel()], u_hi[back.ravel()]  # (2 q m, q)
    rows = np.arange(m)
    out_hi = np.stack([f_hi[j * m + rows, j] for j in range(q)], axis=1)
    out_lo = np.stack([f_lo[(q + j) * m + rows, j] for j in range(q)], axis=1)
    # the values attained: at the centres of each output's two faces (where its extremes lie)
    pts = 0.5 * (uniq[:, :p] + uniq[:, p:])
    with np.errstate(all="ignore"):
        vals = np.abs(np.stack([np.asarray(v, float) for v in f(*pts.T)], axis=1))[back.ravel()]
    idx = np.stack(
        [np.where(vals[j * m + rows, j] >= vals[(q + j) * m + rows, j], j * m, (q + j) * m) + rows for j in range(q)],
        axis=1,
    )
    centre = np.stack([vals[idx[:, j], j] for j in range(q)], axis=1)
    where = pts[back.ravel()][idx]  # (m, q, p)
    return out_lo, out_hi, centre, width, where
