"""Second-order Taylor models with a proven remainder, vectorised over many boxes.

A ``Taylor2`` holds, for ``m`` boxes at once, a function of the box's ``p`` variables as

    F(z) ∈ c + Σ_i L_i ε_i + Σ_ij Q_ij ε_i ε_j ± e,   ε_i = (z_i - mid_i) / rad_i ∈ [-1, 1],

``c`` (m,), ``L`` (p, m), ``Q`` (p, p, m) symmetric, ``e`` (m,) >= 0: for *every* z in the box,
the polynomial is within ``e`` of F. Affine arithmetic (``rsca_gym.affine``) keeps the first-order
terms of every intermediate exact, but bounds each product's second-order part on its own, so
second-order terms that cancel in the end (an offset times a curvature, appearing in the motion and
again in the foot point) are counted twice over; here they are carried exactly and cancel, and
only third-order terms reach the remainder. Every operation keeps the invariant:

- ``+ - *``: exact polynomial parts up to order 2; the product's terms of orders 3 and 4 are
  bounded by the ranges of the factors' parts (``_ranges``) and added to ``e``;
- ``sin, cos, arctan, sqrt, 1/x``: Taylor's theorem at the centre to order 2 in the Taylor model
  ``δ = x - c``, with the third derivative enclosed over the whole range by interval arithmetic:
  ``|φ'''(ξ) δ^3 / 6| <= max|φ'''| r^3 / 6``;
- piecewise-linear tables: the segment's line at the centre plus the exact extremes of the
  deviation at the range's ends and nodes (first order: a table of a smooth function on a fine
  grid deviates from its line by a second-order amount, which the remainder carries);
- rounding: every float result's error is bounded by ``ROUND`` times the magnitudes it was computed
  from and added to ``e``; libm's sin, cos and arctan are trusted to ``interval.LIBM_ULPS`` ulps.

An operation that cannot be enclosed (1/x over a range reaching 0, sqrt of a range reaching 0, a
NaN) gives *unknown*: ``e = inf``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from . import interval as iv
from .affine import ROUND, _Form, _up, enclose_forms, pl_deviation, pl_fallback
from .interval import Interval, PiecewiseLinear

__all__ = ["Taylor2", "enclose", "variables"]

_INF = np.inf
_LIBM = iv.LIBM_ULPS * 2.0**-52  # relative error of a libm result
_DERIV = _LIBM + 16 * ROUND  # relative error of a derivative computed at a point (libm and a few roundings)


def _ranges(L: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(RL, q_lo, q_hi)``: Σ|L_i| and an enclosure [q_lo, q_hi] of Σ Q_ij ε_i ε_j over the box
    (the diagonal's ε_i^2 ∈ [0, 1] keeps its sign; the rest by |Q_ij|), rounded outward."""
    RL = _up(np.abs(L).sum(axis=0))
    d = np.einsum("iim->im", Q)
    off = _up(np.abs(Q).sum(axis=(0, 1)) - np.abs(d).sum(axis=0) + ROUND * np.abs(Q).sum(axis=(0, 1)))
    q_lo = -_up(-np.minimum(d, 0.0).sum(axis=0) + off)
    q_hi = _up(np.maximum(d, 0.0).sum(axis=0) + off)
    return RL, q_lo, q_hi


_SLACK = 2.0**-44  # the float evaluation's error bound in ``_poly_max``, relative to its terms' magnitudes


def _poly_max(c: np.ndarray, L: np.ndarray, Q: np.ndarray, rounds: int = 2) -> np.ndarray:
    """An upper bound (m,) of max over ε in [-1, 1]^p of c + L·ε + εᵀQε (Q symmetric).

    A variable whose partial derivative L_i + 2 Σ_j Q_ij ε_j keeps its sign on the box (|L_i| >
    2 Σ_j |Q_ij|) takes its maximum at the end sign(L_i): it is fixed there and the polynomial
    restricted to the face (``rounds`` times). The rest is bounded one variable at a time, each
    1-D quadratic L_k ε + Q_kk ε² by its exact maximum over [-1, 1], the cross terms by
    Σ |Q_kl|. Every float result is within ``_SLACK`` times the magnitude of the terms it is
    computed from (at most (p + 1)^2 terms, each at most |c| + Σ|L| + Σ|Q|), added at the end."""
    mag = _up(np.abs(c) + np.abs(L).sum(axis=0) + np.abs(Q).sum(axis=(0, 1)))
    tol = _SLACK * mag
    fixed = np.zeros_like(L)  # the fixed variables' ends (±1), 0 where free
    free = np.ones(L.shape, bool)
    c1, L1 = c, L
    for _ in range(rounds):
        Qf = Q * (free[:, None, :] & free[None, :, :])
        mono = free & (np.abs(L1) - 2.0 * np.abs(Qf).sum(axis=1) > tol)
        if not mono.any():
            break
        fixed = np.where(mono, np.sign(L1), fixed)
        free &= ~mono
        c1 = c + (L * fixed).sum(axis=0) + np.einsum("ijm,im,jm->m", Q, fixed, fixed)
        L1 = np.where(free, L + 2.0 * np.einsum("ijm,jm->im", Q, fixed), 0.0)
    Qf = Q * (free[:, None, :] & free[None, :, :])
    d = np.einsum("iim->im", Qf)
    off = np.abs(Qf).sum(axis=(0, 1)) - np.abs(d).sum(axis=0)
    a = np.abs(L1)
    concave = (d < 0.0) & (a < -2.0 * d)
    g = np.where(concave, a * a / np.where(concave, -4.0 * d, 1.0), a + d)
    return c1 + g.sum(axis=0) + off + 2.0 * tol


class Taylor2(_Form):
    """``c + L·ε + εᵀQε ± e`` over ``m`` boxes; see the module docstring."""

    __slots__ = ("L", "Q", "c", "e")
    __array_priority__ = 100

    def __init__(self, c: np.ndarray, L: np.ndarray, Q: np.ndarray, e: np.ndarray) -> None:
        bad = ~np.isfinite(c + e + L.sum(axis=0) + Q.sum(axis=(0, 1)))
        if bad.any():  # unknown: the whole line
            c, L, Q, e = np.where(bad, 0.0, c), np.where(bad, 0.0, L), np.where(bad, 0.0, Q), np.where(bad, _INF, e)
        self.c, self.L, self.Q, self.e = c, L, Q, e

    def _set_e(self, e: np.ndarray) -> Taylor2:
        """Set the remainder (the last step of an operation); a non-finite one makes the box unknown."""
        bad = ~np.isfinite(e)
        if bad.any():
            self.c, self.L, self.Q = np.where(bad, 0.0, self.c), np.where(bad, 0.0, self.L), np.where(bad, 0.0, self.Q)
            e = np.where(bad, _INF, e)
        self.e = e
        return self

    def exact(self) -> Taylor2:
        """The polynomial part alone (remainder 0): a function defined exactly by its coefficients."""
        return Taylor2(self.c, self.L, self.Q, np.zeros_like(self.e))

    @classmethod
    def constant(cls, v, like: Taylor2) -> Taylor2:
        c = np.broadcast_to(np.asarray(v, np.float64), like.c.shape).copy()
        return cls(c, np.zeros_like(like.L), np.zeros_like(like.Q), np.zeros_like(like.e))

    def _parts(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R_L, R_Q)``: bounds of |L·ε| and |εᵀQε| over the box."""
        RL, q_lo, q_hi = _ranges(self.L, self.Q)
        return RL, np.maximum(-q_lo, q_hi)

    @property
    def radius(self) -> np.ndarray:
        """An upper bound of |F - c| over each box."""
        RL, RQ = self._parts()
        return _up(RL + RQ + self.e)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Outward-rounded enclosure ``(lo, hi)`` ((m,) each) of the function over each box: the
        polynomial's range by ``_poly_max`` (its monotone variables at their ends), plus ``e``."""
        e = np.where(np.isnan(self.e), _INF, self.e)
        with np.errstate(all="ignore"):
            hi = iv._up(_poly_max(self.c, self.L, self.Q) + e)
            lo = iv._down(-_up(_poly_max(-self.c, -self.L, -self.Q) + e))
        return np.where(np.isnan(lo), -_INF, lo), np.where(np.isnan(hi), _INF, hi)

    def _mags(self) -> np.ndarray:
        return np.abs(self.c) + np.abs(self.L).sum(axis=0) + np.abs(self.Q).sum(axis=(0, 1))

    # ------------------------------------------------------------ arithmetic
    def __add__(self, other) -> Taylor2:
        k = self._scalar(other)
        if k is not None:
            c = self.c + k
            return Taylor2(c, self.L, self.Q, _up(self.e + ROUND * np.abs(c)))
        out = Taylor2(self.c + other.c, self.L + other.L, self.Q + other.Q, self.e)
        return out._set_e(_up(self.e + other.e + ROUND * out._mags()))

    __radd__ = __add__

    def __neg__(self) -> Taylor2:
        return Taylor2(-self.c, -self.L, -self.Q, self.e)

    def __mul__(self, other) -> Taylor2:
        k = self._scalar(other)
        if k is not None:
            out = Taylor2(k * self.c, k * self.L, k * self.Q, self.e)
            return out._set_e(_up(np.abs(k) * self.e + ROUND * out._mags()))
        x, y = self, other
        cxL, cyL = x.c * y.L, y.c * x.L
        outer = np.einsum("im,jm->ijm", x.L, y.L)
        cxQ, cyQ = x.c * y.Q, y.c * x.Q
        Q = cxQ + cyQ + 0.5 * (outer + outer.transpose(1, 0, 2))
        out = Taylor2(x.c * y.c, cxL + cyL, Q, x.e)
        RLx, RQx = x._parts()
        RLy, RQy = y._parts()
        high = RLx * RQy + RQx * RLy + RQx * RQy  # the terms of orders 3 and 4
        err = high + x.e * (RLy + RQy + y.e) + y.e * (RLx + RQx) + np.abs(x.c) * y.e + np.abs(y.c) * x.e
        mags = (
            out._mags()
            + (np.abs(cxL) + np.abs(cyL)).sum(axis=0)
            + (np.abs(cxQ) + np.abs(cyQ) + np.abs(outer)).sum(axis=(0, 1))
            + high
        )
        return out._set_e(_up(err + ROUND * mags))

    __rmul__ = __mul__

    # ------------------------------------------------------------ elementary functions
    def _series(self, f0, d1, d2, d3: Interval, f_err: np.ndarray | None = None) -> Taylor2:
        """φ(self) from φ(c) = ``f0``, φ'(c) = ``d1``, φ''(c) = ``d2`` (relative errors ``_DERIV``)
        and an enclosure ``d3`` of φ''' over the whole range."""
        delta = Taylor2(np.zeros_like(self.c), self.L, self.Q, self.e)
        r = delta.radius
        sq = delta * delta
        out = delta * d1 + sq * (0.5 * d2) + f0
        m3 = np.maximum(np.abs(d3.lo), np.abs(d3.hi))
        if f_err is None:
            f_err = np.spacing(np.abs(f0))
        rem = m3 * _up(r * r * r) / 6.0 + f_err + _DERIV * (np.abs(d1) * r + np.abs(d2) * r * r)
        return out._set_e(_up(out.e + rem * (1.0 + 4 * ROUND)))

    def reciprocal(self) -> Taylor2:
        """1 / self; unknown where the range reaches 0."""
        lo, hi = self.bounds()
        ok = (lo > 0.0) | (hi < 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.where(ok, self.c, 1.0)
            x = Interval(np.where(ok, lo, 1.0), np.where(ok, hi, 1.0))
            inv = x.reciprocal()
            d3 = -6.0 * (inv * inv) * (inv * inv)  # -6 / x^4
            f0 = 1.0 / c
            out = self._series(f0, -f0 * f0, 2.0 * f0 * f0 * f0, d3)
        return Taylor2(out.c, out.L, out.Q, np.where(ok, out.e, _INF))

    def __truediv__(self, other) -> Taylor2:
        if isinstance(other, Taylor2):
            return self * other.reciprocal()
        k = self._scalar(other)
        out = Taylor2(self.c / k, self.L / k, self.Q / k, self.e)
        return out._set_e(_up(self.e / np.abs(k) + ROUND * out._mags()))

    def sin(self) -> Taylor2:
        lo, hi = self.bounds()
        s, co = np.sin(self.c), np.cos(self.c)
        c_lo, c_hi = iv._cos_bounds(lo, hi)
        return self._series(s, co, -s, Interval(-c_hi, -c_lo), iv.LIBM_ULPS * np.spacing(np.abs(s)))

    def cos(self) -> Taylor2:
        lo, hi = self.bounds()
        s, co = np.sin(self.c), np.cos(self.c)
        s_lo, s_hi = iv._sin_bounds(lo, hi)
        return self._series(co, -s, -co, Interval(s_lo, s_hi), iv.LIBM_ULPS * np.spacing(np.abs(co)))

    def arctan(self) -> Taylor2:
        x = self.interval()
        q = (x.square() + 1.0).reciprocal()
        d3 = (x.square() * 6.0 - 2.0) * q * q * q  # (6 x^2 - 2) / (1 + x^2)^3
        c = self.c
        w = 1.0 / (1.0 + c * c)
        f0 = np.arctan(c)
        return self._series(f0, w, -2.0 * c * w * w, d3, iv.LIBM_ULPS * np.spacing(np.abs(f0)))

    def sqrt(self) -> Taylor2:
        """sqrt; unknown where the range reaches x <= 0."""
        lo, hi = self.bounds()
        ok = lo > 0.0
        x = Interval(np.where(ok, lo, 1.0), np.where(ok, hi, 1.0))
        root = iv.sqrt(x)
        d3 = 0.375 * (x * x * root).reciprocal()  # 3/8 x^(-5/2)
        c = np.where(ok, self.c, 1.0)
        f0 = np.sqrt(c)
        out = self._series(f0, 0.5 / f0, -0.25 / (c * f0), d3)
        return Taylor2(out.c, out.L, out.Q, np.where(ok, out.e, _INF))

    def piecewise(self, fn: PiecewiseLinear) -> Taylor2:
        """``fn(self)``: the segment's line at the centre plus the exact extremes of the deviation
        (``affine.pl_deviation``); wide ranges take the interval enclosure."""
        lo, hi = self.bounds()
        f0, slope, shift, half, pad, many = pl_deviation(fn, self.c, lo, hi)
        out = Taylor2(f0 + shift, slope * self.L, slope * self.Q, self.e)
        err = np.abs(slope) * self.e + half + pad
        out._set_e(_up(err + ROUND * (out._mags() + np.abs(shift) + np.abs(slope) * self.radius)))
        if np.any(many):
            mid, w = pl_fallback(fn, lo, hi)
            out = Taylor2(
                np.where(many, mid, out.c),
                np.where(many, 0.0, out.L),
                np.where(many, 0.0, out.Q),
                np.where(many, w, out.e),
            )
        return out

    def __repr__(self) -> str:
        return f"Taylor2(m={self.c.shape[0]}, p={self.L.shape[0]})"


def variables(lo: np.ndarray, hi: np.ndarray) -> list[Taylor2]:
    """The ``p`` coordinates of ``m`` boxes ``[lo, hi]`` ((m, p) each) as ``mid + rad ε``."""
    lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
    m, p = lo.shape
    mid = 0.5 * (lo + hi)
    rad = _up(np.maximum(hi - mid, mid - lo))
    out = []
    for i in range(p):
        L = np.zeros((p, m))
        L[i] = rad[:, i]
        out.append(Taylor2(mid[:, i].copy(), L, np.zeros((p, p, m)), np.zeros(m)))
    return out


def enclose(f: Callable[..., list], lo: np.ndarray, hi: np.ndarray):
    """What ``interval.enclose`` gives, from Taylor models: per box and output the enclosure
    ``(lo, hi)`` ((m, q) each), f at the centre ((m, q)), and for the split choice each
    variable's share of the enclosure's width, (|L_i| + 2 Σ_j |Q_ij|) / rad_i ((m, q, p), scaled
    like a gradient: cutting variable i in two halves its linear term and divides its quadratic
    terms by two or four)."""
    return enclose_forms(f, lo, hi, variables, lambda fx: np.abs(fx.L) + 2.0 * np.abs(fx.Q).sum(axis=1))
