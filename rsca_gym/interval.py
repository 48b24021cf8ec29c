"""Interval arithmetic with gradient enclosures (forward mode), vectorised over many boxes.

An ``Interval`` holds, for ``m`` boxes at once, an enclosure ``[lo, hi]`` (shape (m,)) of a
function's value over each box and, optionally, an enclosure ``[glo, ghi]`` (shape (m, p)) of its
gradient with respect to the ``p`` box variables. Every operation encloses its exact result:

- ``+ - * /`` and ``sqrt`` are correctly rounded in IEEE 754 double, so the computed bound moved
  one ulp outward (``np.nextafter``) encloses the real one;
- ``sin``, ``cos``, ``arctan`` come from the platform's libm, which is not correctly rounded;
  their bounds are moved ``LIBM_ULPS`` ulps outward (glibc documents at most 1-2 ulp for these
  functions on x86-64), and their extrema are found with a slack far larger than any rounding.

The mean-value form ``f(X) ⊆ f(c) + ∇f(X)(X - c)`` (``mean_value``) is what makes the bounds
tight: a residual ``f(x) - (A x + B u)`` is a difference of nearly equal terms, and plain
interval evaluation loses that cancellation, while the gradient enclosure keeps it.

Functions written with ``+ - * /`` and the module functions ``sin``, ``cos``, ``arctan``,
``sqrt`` run unchanged on floats (numpy arrays) and on ``Interval``: the point value and the
enclosure come from one source text.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = [
    "LIBM_ULPS",
    "Interval",
    "PiecewiseLinear",
    "arctan",
    "cos",
    "enclose",
    "mean_value",
    "sin",
    "sqrt",
    "variables",
]

LIBM_ULPS = 4  # outward widening of libm results (sin, cos, arctan), in ulps
_INF = np.inf
_TWO_PI = 2.0 * math.pi
_REL = 2.0**-51  # outward rounding: twice the largest relative ulp
_ABS = 2.0**-1000  # and an absolute floor far above the subnormal spacing
_SLACK = 1e-9  # extremum tests of sin/cos: an extremum this close to the interval counts as inside


def _down(a: np.ndarray) -> np.ndarray:
    """A float below every real that rounds to ``a`` (a correctly rounded result lies within
    half an ulp, and ulp(a) <= 2^-52 |a|; the absolute term covers results near 0)."""
    return a - (np.abs(a) * _REL + _ABS)


def _up(a: np.ndarray) -> np.ndarray:
    return a + (np.abs(a) * _REL + _ABS)


def _unknown_nan(a: np.ndarray, fill: float) -> np.ndarray:
    if np.isnan(a).any():
        return np.where(np.isnan(a), fill, a)
    return a


def _widen(lo: np.ndarray, hi: np.ndarray, ulps: int) -> tuple[np.ndarray, np.ndarray]:
    return lo - ulps * np.spacing(np.abs(lo)), hi + ulps * np.spacing(np.abs(hi))


def _mul_bounds(alo, ahi, blo, bhi) -> tuple[np.ndarray, np.ndarray]:
    """Outward-rounded enclosure of [alo, ahi] * [blo, bhi] (elementwise, broadcasting)."""
    p1, p2, p3, p4 = alo * blo, alo * bhi, ahi * blo, ahi * bhi
    lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
    hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    return _down(lo), _up(hi)


class Interval:
    """Enclosures of a function's value (``lo``, ``hi``: (m,)) and, if tracked, of its gradient
    (``glo``, ``ghi``: (m, p)) over ``m`` boxes. Build inputs with ``variables``."""

    __slots__ = ("ghi", "glo", "hi", "lo")
    __array_priority__ = 100  # numpy scalars and arrays defer to Interval's operators

    def __init__(self, lo, hi, glo=None, ghi=None) -> None:
        # a NaN bound (inf - inf, 0 * inf) means "unknown": the whole line, which encloses anything
        self.lo, self.hi = (
            _unknown_nan(np.asarray(lo, dtype=np.float64), -_INF),
            _unknown_nan(np.asarray(hi, dtype=np.float64), _INF),
        )
        if glo is not None:
            glo, ghi = _unknown_nan(glo, -_INF), _unknown_nan(ghi, _INF)
        self.glo, self.ghi = glo, ghi
        if np.any(self.lo > self.hi):
            raise ValueError("an interval's lower bound exceeds its upper bound")

    @property
    def has_grad(self) -> bool:
        return self.glo is not None

    @property
    def mid(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    # ------------------------------------------------------------ arithmetic
    def _coerce(self, other) -> Interval:
        if isinstance(other, Interval):
            return other
        v = np.asarray(other, dtype=np.float64)
        if v.ndim and v.shape != self.lo.shape:
            raise ValueError(f"cannot combine an Interval over {self.lo.shape} boxes with an array {v.shape}")
        v = np.broadcast_to(v, self.lo.shape)
        g = None if self.glo is None else np.zeros_like(self.glo)
        return Interval(v, v, g, None if g is None else g.copy())

    def _chain(self, dlo, dhi) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Gradient of f(self) given an enclosure [dlo, dhi] of f' over self's value interval."""
        if self.glo is None:
            return None, None
        return _mul_bounds(dlo[:, None], dhi[:, None], self.glo, self.ghi)

    def __add__(self, other) -> Interval:
        o = self._coerce(other)
        g = (None, None) if self.glo is None else (_down(self.glo + o.glo), _up(self.ghi + o.ghi))
        return Interval(_down(self.lo + o.lo), _up(self.hi + o.hi), *g)

    __radd__ = __add__

    def __neg__(self) -> Interval:
        g = (None, None) if self.glo is None else (-self.ghi, -self.glo)
        return Interval(-self.hi, -self.lo, *g)

    def __sub__(self, other) -> Interval:
        return self + (-self._coerce(other))

    def __rsub__(self, other) -> Interval:
        return self._coerce(other) + (-self)

    def __mul__(self, other) -> Interval:
        o = self._coerce(other)
        lo, hi = _mul_bounds(self.lo, self.hi, o.lo, o.hi)
        if self.glo is None:
            return Interval(lo, hi)
        a_lo, a_hi = _mul_bounds(self.lo[:, None], self.hi[:, None], o.glo, o.ghi)
        b_lo, b_hi = _mul_bounds(o.lo[:, None], o.hi[:, None], self.glo, self.ghi)
        return Interval(lo, hi, _down(a_lo + b_lo), _up(a_hi + b_hi))

    __rmul__ = __mul__

    def reciprocal(self) -> Interval:
        """1 / self; where the interval contains 0 the result is the whole line (unknown)."""
        zero = (self.lo <= 0.0) & (self.hi >= 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            lo, hi = _down(1.0 / self.hi), _up(1.0 / self.lo)
            sq = Interval(self.lo, self.hi).square()
            d_lo, d_hi = -_up(1.0 / _down(sq.lo)), -_down(1.0 / _up(sq.hi))  # -1 / x^2
        lo, hi = np.where(zero, -_INF, lo), np.where(zero, _INF, hi)
        d_lo, d_hi = np.where(zero, -_INF, d_lo), np.where(zero, _INF, d_hi)
        return Interval(lo, hi, *self._chain(d_lo, d_hi))

    def __truediv__(self, other) -> Interval:
        return self * self._coerce(other).reciprocal()

    def __rtruediv__(self, other) -> Interval:
        return self._coerce(other) * self.reciprocal()

    def square(self) -> Interval:
        """self^2, tighter than self * self (the value is never negative)."""
        a, b = np.abs(self.lo), np.abs(self.hi)
        lo = np.where((self.lo <= 0.0) & (self.hi >= 0.0), 0.0, _down(np.minimum(a, b) ** 2))
        hi = _up(np.maximum(a, b) ** 2)
        two_lo, two_hi = 2.0 * self.lo, 2.0 * self.hi  # exact
        return Interval(lo, hi, *self._chain(two_lo, two_hi))

    def __repr__(self) -> str:
        return f"Interval(lo={self.lo!r}, hi={self.hi!r}, grad={'yes' if self.has_grad else 'no'})"


def variables(lo: np.ndarray, hi: np.ndarray, grad: bool = True) -> list[Interval]:
    """The ``p`` coordinates of ``m`` boxes ``[lo, hi]`` ((m, p) each) as Intervals, with unit
    gradients if ``grad``."""
    lo, hi = np.atleast_2d(lo), np.atleast_2d(hi)
    m, p = lo.shape
    out = []
    for i in range(p):
        if grad:
            g = np.zeros((m, p))
            g[:, i] = 1.0
            out.append(Interval(lo[:, i], hi[:, i], g, g.copy()))
        else:
            out.append(Interval(lo[:, i], hi[:, i]))
    return out


# ---------------------------------------------------------------- elementary functions
def _brings_own(x) -> bool:
    """A number type with its own elementary functions (``affine.Affine``), not a float or array."""
    return not isinstance(x, (np.ndarray, np.generic, float, int)) and hasattr(x, "piecewise")


def _sin_bounds(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of sin over [lo, hi]: endpoint values widened, extrema +-1 where (within
    ``_SLACK``) a crest pi/2 + 2 pi k or a trough -pi/2 + 2 pi k lies in the interval."""
    a, b = np.sin(lo), np.sin(hi)
    vlo, vhi = _widen(np.minimum(a, b), np.maximum(a, b), LIBM_ULPS)
    wide = hi - lo >= _TWO_PI - _SLACK
    k_top = np.ceil((lo - math.pi / 2) / _TWO_PI - _SLACK)
    top = wide | (math.pi / 2 + _TWO_PI * k_top <= hi + _SLACK)
    k_bot = np.ceil((lo + math.pi / 2) / _TWO_PI - _SLACK)
    bot = wide | (-math.pi / 2 + _TWO_PI * k_bot <= hi + _SLACK)
    return np.where(bot, -1.0, np.maximum(vlo, -1.0)), np.where(top, 1.0, np.minimum(vhi, 1.0))


def _cos_bounds(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure of cos over [lo, hi] (crests 2 pi k, troughs pi + 2 pi k), as ``_sin_bounds``."""
    a, b = np.cos(lo), np.cos(hi)
    vlo, vhi = _widen(np.minimum(a, b), np.maximum(a, b), LIBM_ULPS)
    wide = hi - lo >= _TWO_PI - _SLACK
    k_top = np.ceil(lo / _TWO_PI - _SLACK)
    top = wide | (_TWO_PI * k_top <= hi + _SLACK)
    k_bot = np.ceil((lo - math.pi) / _TWO_PI - _SLACK)
    bot = wide | (math.pi + _TWO_PI * k_bot <= hi + _SLACK)
    return np.where(bot, -1.0, np.maximum(vlo, -1.0)), np.where(top, 1.0, np.minimum(vhi, 1.0))


def sin(x):
    """sin of a float array or an Interval."""
    if not isinstance(x, Interval):
        return x.sin() if _brings_own(x) else np.sin(x)
    lo, hi = _sin_bounds(x.lo, x.hi)
    return Interval(lo, hi, *x._chain(*_cos_bounds(x.lo, x.hi)))


def cos(x):
    """cos of a float array or an Interval."""
    if not isinstance(x, Interval):
        return x.cos() if _brings_own(x) else np.cos(x)
    lo, hi = _cos_bounds(x.lo, x.hi)
    slo, shi = _sin_bounds(x.lo, x.hi)
    return Interval(lo, hi, *x._chain(-shi, -slo))


def arctan(x):
    """arctan of a float array or an Interval (increasing; derivative 1 / (1 + x^2))."""
    if not isinstance(x, Interval):
        return x.arctan() if _brings_own(x) else np.arctan(x)
    lo, hi = _widen(np.arctan(x.lo), np.arctan(x.hi), LIBM_ULPS)
    sq = Interval(x.lo, x.hi).square()
    d_lo, d_hi = _down(1.0 / _up(1.0 + sq.hi)), _up(1.0 / _down(1.0 + sq.lo))
    return Interval(lo, hi, *x._chain(d_lo, d_hi))


def sqrt(x):
    """sqrt of a float array or an Interval (increasing); where the interval reaches x <= 0 the
    result is unknown (the whole line)."""
    if not isinstance(x, Interval):
        return x.sqrt() if _brings_own(x) else np.sqrt(x)
    bad = x.lo <= 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        lo, hi = _down(np.sqrt(np.maximum(x.lo, 0.0))), _up(np.sqrt(x.hi))
        d_lo, d_hi = _down(0.5 / hi), _up(0.5 / lo)
    lo, hi = np.where(bad, -_INF, lo), np.where(bad, _INF, hi)
    d_lo, d_hi = np.where(bad, -_INF, d_lo), np.where(bad, _INF, d_hi)
    return Interval(lo, hi, *x._chain(d_lo, d_hi))


# ---------------------------------------------------------------- the mean-value form
def mean_value(f: Callable[..., list], lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enclosures ``(lo, hi)`` ((m, q) each) of the ``q`` outputs of ``f`` over the ``m`` boxes
    ``[lo, hi]`` ((m, p)): the mean-value form f(c) + ∇f(X)(X - c), c the box centre, intersected
    with the natural interval extension f(X). ``f`` takes ``p`` arguments and returns ``q`` values."""
    e_lo, e_hi, _, _ = enclose(f, lo, hi)
    return e_lo, e_hi


def enclose(f: Callable[..., list], lo: np.ndarray, hi: np.ndarray):
    """``mean_value``'s enclosures plus, per box and output, an enclosure of f at the centre
    (its midpoint, (m, q): a value f attains up to rounding) and max |∂f_j/∂z_i| over the box
    ((m, q, p)), for branch and bound."""
    lo, hi = np.atleast_2d(np.asarray(lo, float)), np.atleast_2d(np.asarray(hi, float))
    c = 0.5 * (lo + hi)
    over = f(*variables(lo, hi, grad=True))
    at_c = f(*variables(c, c, grad=False))
    dlo, dhi = _down(lo - c), _up(hi - c)  # X - c, rounded outward
    out_lo, out_hi, centre, gmag = [], [], [], []
    for fx, fc in zip(over, at_c, strict=True):
        t_lo, t_hi = _mul_bounds(fx.glo, fx.ghi, dlo, dhi)
        # the sum over the variables, rounded outward at every addition
        s_lo, s_hi = fc.lo.copy(), fc.hi.copy()
        for j in range(t_lo.shape[1]):
            s_lo, s_hi = _down(s_lo + t_lo[:, j]), _up(s_hi + t_hi[:, j])
        out_lo.append(np.maximum(s_lo, fx.lo))
        out_hi.append(np.minimum(s_hi, fx.hi))
        centre.append(fc.mid)
        gmag.append(np.maximum(np.abs(fx.glo), np.abs(fx.ghi)))
    return np.stack(out_lo, axis=1), np.stack(out_hi, axis=1), np.stack(centre, axis=1), np.stack(gmag, axis=1)


# ---------------------------------------------------------------- tabulated functions
class PiecewiseLinear:
    """``np.interp(x, xs, ys)`` as a function of floats or Intervals (``xs`` increasing).

    Over an interval the value lies between the end values and the node values inside (found by
    a sparse range table, O(1) per query); the slopes of the segments met enclose the
    generalised gradient, which is what the mean-value form needs of a Lipschitz function
    (Lebourg's mean-value theorem). Outside ``[xs[0], xs[-1]]`` np.interp is constant: slope 0.
    Bounds are widened by ``8`` ulps of the table's largest value for np.interp's own rounding.
    """

    def __init__(self, xs: np.ndarray, ys: np.ndarray) -> None:
        self.xs, self.ys = np.asarray(xs, float), np.asarray(ys, float)
        if self.xs.ndim != 1 or self.xs.shape != self.ys.shape or np.any(np.diff(self.xs) <= 0):
            raise ValueError("PiecewiseLinear needs increasing xs and ys of the same 1-D shape")
        slopes = np.diff(self.ys) / np.diff(self.xs)
        self._val_tab = _range_tables(self.ys)
        self._slope_tab = _range_tables(slopes)
        self._pad = 8.0 * float(np.spacing(np.max(np.abs(self.ys))))
        self._spad = 1e-12 * float(np.max(np.abs(slopes)))

    def __call__(self, x):
        if not isinstance(x, Interval):
            return x.piecewise(self) if _brings_own(x) else np.interp(x, self.xs, self.ys)
        xs, n = self.xs, self.xs.size
        a, b = np.interp(x.lo, xs, self.ys), np.interp(x.hi, xs, self.ys)
        i_lo = np.clip(np.searchsorted(xs, x.lo, side="right") - 1, 0, n - 2)
        i_hi = np.clip(np.searchsorted(xs, x.hi, side="right") - 1, 0, n - 2)
        n_lo, n_hi = _range_query(self._val_tab, i_lo + 1, i_hi + 1)  # nodes strictly inside
        lo = np.minimum(np.minimum(a, b), n_lo) - self._pad
        hi = np.maximum(np.maximum(a, b), n_hi) + self._pad
        if x.glo is None:
            return Interval(lo, hi)
        s_lo, s_hi = _range_query(self._slope_tab, i_lo, i_hi + 1)
        outside = (x.lo < xs[0]) | (x.hi > xs[-1])
        s_lo = np.where(outside, np.minimum(s_lo, 0.0), s_lo) - self._spad
        s_hi = np.where(outside, np.maximum(s_hi, 0.0), s_hi) + self._spad
        return Interval(lo, hi, *x._chain(s_lo, s_hi))


def _range_tables(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sparse tables: row k holds min / max of v[i : i + 2^k] (padded with the last value)."""
    levels = max(1, int(np.ceil(np.log2(max(v.size, 2)))) + 1)
    mins, maxs = [v.copy()], [v.copy()]
    for k in range(1, levels):
        step = 1 << (k - 1)
        prev_min, prev_max = mins[-1], maxs[-1]
        sh_min = np.concatenate([prev_min[step:], np.full(step, prev_min[-1])])
        sh_max = np.concatenate([prev_max[step:], np.full(step, prev_max[-1])])
        mins.append(np.minimum(prev_min, sh_min))
        maxs.append(np.maximum(prev_max, sh_max))
    return np.stack(mins), np.stack(maxs)


def _range_query(tab: tuple[np.ndarray, np.ndarray], i: np.ndarray, j: np.ndarray):
    """min and max of v[i:j] per element (+inf / -inf where the range is empty)."""
    mins, maxs = tab
    length = j - i
    empty = length <= 0
    k = np.floor(np.log2(np.maximum(length, 1))).astype(int)
    i_c = np.clip(i, 0, mins.shape[1] - 1)
    j_c = np.clip(j - (1 << k), 0, mins.shape[1] - 1)
    lo = np.minimum(mins[k, i_c], mins[k, j_c])
    hi = np.maximum(maxs[k, i_c], maxs[k, j_c])
    return np.where(empty, _INF, lo), np.where(empty, -_INF, hi)
