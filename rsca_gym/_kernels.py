"""The shield's per-step work compiled with numba (imported only through ``rsca_gym.fast``).

Each kernel is the compiled twin of a numpy reference named in its docstring, and only where it
pays (measured by ``benchmarks/``; the pre-check's boxes and the QP answers' verification gained
1-2 µs and stay numpy). ``envelope_frames`` (other cars' envelopes, ``envelopes.predict_envelope``)
and ``failsafe_frames`` (the ego's fail-safe braking, ``failsafe.failsafe_accelerations``) do their
references' operations in the same order, so they are bit-identical too. The checks ``step_ok`` and ``plan_ok`` return the reference's boolean
unless a value lies within a few ulps of its bound (their sums run in index order, BLAS may sum in
another; every bound they test already holds ``ARITHMETIC_MARGIN``); ``bind_bounds`` does the
reference's elementwise operations in the same order, so its arrays are bit-identical. No value
that reaches a QP, a plan or a Decision is computed differently: ``tests/test_fast_path.py`` runs
both paths in lockstep and finds every Decision identical to the bit. NaN fails every comparison,
as in the references. Compiled once per machine and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["bind_bounds", "envelope_frames", "failsafe_frames", "plan_ok", "step_ok"]


@njit(cache=True, nogil=True)
def step_ok(
    C: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    psi: np.ndarray,
    up: np.ndarray,
    down: np.ndarray,
    lo: float,
    hi: float,
) -> bool:
    """The component ``y_j = C_j [x; u; psi]`` at every instant j of one step, moved out by
    ``up_j``/``down_j``, inside ``[lo, hi]``; reference: ``BetweenSamples.step_ok``."""
    n, m = x.shape[0], u.shape[0]
    for j in range(C.shape[0]):
        y = 0.0
        for i in range(n):
            y += C[j, i] * x[i]
        for i in range(m):
            y += C[j, n + i] * u[i]
        for i in range(psi.shape[0]):
            y += C[j, n + m + i] * psi[i]
        if not (y + up[j] <= hi and y - down[j] >= lo):
            return False
    return True


@njit(cache=True, nogil=True)
def plan_ok(
    C: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    psi: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    up: np.ndarray,
    down: np.ndarray,
    up0: np.ndarray,
    down0: np.ndarray,
) -> bool:
    """Every stage l of a plan (``x (L, n)``, ``u (L, m)``, ``psi (L, p)``) between its samples:
    ``C_j [x_l; u_l; psi_l]`` moved out by ``up``/``down`` (stage 0 by ``up0``/``down0``) inside
    ``[lo_l, hi_l]``; reference: ``BetweenSamples.plan_ok``."""
    # the sum is step_ok's, written out: a shared helper taking the stage's row views measured
    # 3x slower here (12.1 against 3.9 us per plan)
    n, m, p = x.shape[1], u.shape[1], psi.shape[1]
    for s in range(x.shape[0]):
        a = up0 if s == 0 else up
        b = down0 if s == 0 else down
        for j in range(C.shape[0]):
            y = 0.0
            for i in range(n):
                y += C[j, i] * x[s, i]
            for i in range(m):
                y += C[j, n + i] * u[s, i]
            for i in range(p):
                y += C[j, n + m + i] * psi[s, i]
            if not (y + a[j] <= hi[s] and y - b[j] >= lo[s]):
                return False
    return True


@njit(cache=True, nogil=True)
def bind_bounds(
    rl: np.ndarray,
    ru: np.ndarray,
    z_lb: np.ndarray,
    z_ub: np.ndarray,
    d_lb: np.ndarray,
    d_ub: np.ndarray,
    arith: float,
    solver_margin: float,
    inf: float,
    c: int,
    room_down: float,
    room_up: float,
    start: int,
    n: int,
):
    """A robust filter's bound schedule from the raw bounds ``rl``, ``ru`` (n_alt, T_pad n) and the
    tiled Z and D bounds (T_pad n,): ``(tl, tu, pre, stage_lb, stage_ub, first_blocked)`` with the
    same operations per entry, in the same order, as ``ScheduleBinding._bind`` with
    ``RSCA._tighten`` (elementwise, so bit-identical): X_t ⊖ Z moved in by the room between
    samples on component ``c`` (-1: none), the pre-check boxes X_t ⊖ D inside by ``arith``
    ((T_pad, n_alt, 2, n)), the stage bounds with the solver margin clipped at ±``inf``, and per
    alternative the first step from ``start`` whose stage box is empty (-1: none)."""
    n_alt, flat = rl.shape
    T_pad = flat // n
    tl = np.empty((n_alt, T_pad, n))
    tu = np.empty((n_alt, T_pad, n))
    stage_lb = np.empty((n_alt, T_pad, n))
    stage_ub = np.empty((n_alt, T_pad, n))
    pre = np.empty((T_pad, n_alt, 2, n))
    first = np.full(n_alt, -1, dtype=np.int64)
    for i in range(n_alt):
        for t in range(T_pad):
            for j in range(n):
                e = t * n + j
                lo = rl[i, e] - z_lb[e]
                hi = ru[i, e] - z_ub[e]
                if j == c:
                    lo += room_down
                    hi -= room_up
                tl[i, t, j] = lo
                tu[i, t, j] = hi
                pre[t, i, 0, j] = (rl[i, e] - d_lb[e]) + arith
                pre[t, i, 1, j] = (ru[i, e] - d_ub[e]) - arith
                s_lo = lo + solver_margin
                s_hi = hi - solver_margin
                stage_lb[i, t, j] = inf if s_lo > inf else s_lo
                stage_ub[i, t, j] = -inf if s_hi < -inf else s_hi
                if first[i] < 0 and t >= start and lo > hi:
                    first[i] = t
    return tl, tu, pre, stage_lb, stage_ub, first


@njit(cache=True, nogil=True)
def envelope_frames(
    x0: np.ndarray,
    v0: np.ndarray,
    n_frames: int,
    dt: float,
    acc_max: float,
    vmin: float,
    vmax: float,
    fast_speed: np.ndarray,
    cos_fast: np.ndarray,
    cos_slow: np.ndarray,
    crashed: np.ndarray,
    cc: np.ndarray,
    margin_x: float,
    margin_v: float,
    speed_floor: np.ndarray,
):
    """``(x_lo, x_hi, v_lo, v_hi)`` (M, F + 1): the interval recurrence of
    ``envelopes.predict_envelope`` (its reference), per vehicle, with the same operations in the
    same order (elementwise, so bit-identical)."""
    M = x0.shape[0]
    x_lo = np.empty((M, n_frames + 1))
    x_hi = np.empty((M, n_frames + 1))
    v_lo = np.empty((M, n_frames + 1))
    v_hi = np.empty((M, n_frames + 1))
    for i in range(M):
        x_lo[i, 0] = x0[i] - margin_x
        x_hi[i, 0] = x0[i] + margin_x
        v_lo[i, 0] = v0[i] - margin_v
        v_hi[i, 0] = v0[i] + margin_v
        for j in range(n_frames):
            lo, hi = v_lo[i, j], v_hi[i, j]
            if crashed[i]:
                c_lo, c_hi = cc[i], cc[i]
            else:
                c_lo = cos_fast[i] if lo >= fast_speed[i] else cos_slow[i]
                c_hi = 1.0
            p1, p2, p3, p4 = lo * c_lo, lo * c_hi, hi * c_lo, hi * c_hi
            x_lo[i, j + 1] = x_lo[i, j] + min(min(p1, p2), min(p3, p4)) * dt - margin_x
            x_hi[i, j + 1] = x_hi[i, j] + max(max(p1, p2), max(p3, p4)) * dt + margin_x
            if crashed[i]:
                n_lo, n_hi = lo * (1.0 - dt), hi * (1.0 - dt)
            else:
                n_hi = _up(hi, dt, acc_max, vmin, vmax)
                if lo <= vmax:
                    n_hi = max(n_hi, _up(min(hi, vmax), dt, acc_max, vmin, vmax))
                n_lo = _down(lo, dt, acc_max, vmin, vmax)
                if hi >= vmin:
                    n_lo = min(n_lo, _down(max(lo, vmin), dt, acc_max, vmin, vmax))
            v_lo[i, j + 1] = max(n_lo, speed_floor[i]) - margin_v
            v_hi[i, j + 1] = n_hi + margin_v
    return x_lo, x_hi, v_lo, v_hi


@njit(cache=True, nogil=True, inline="always")
def _up(v: float, dt: float, a: float, vmin: float, vmax: float) -> float:
    if v > vmax:
        return v + (vmax - v) * dt
    if v < vmin:
        return v + max(a, vmin - v) * dt
    return v + a * dt


@njit(cache=True, nogil=True, inline="always")
def _down(v: float, dt: float, a: float, vmin: float, vmax: float) -> float:
    if v < vmin:
        return v + (vmin - v) * dt
    if v > vmax:
        return v + min(-a, vmax - v) * dt
    return v - a * dt


@njit(cache=True, nogil=True)
def failsafe_frames(
    x: float,
    v: float,
    first: float,
    b: float,
    T: float,
    acc_lo: float,
    acc_hi: float,
    mapped: bool,
    frames: int,
    dt: float,
    smin: float,
    smax: float,
    max_frames: int,
    standstill: float,
):
    """``(x_hi, v, accelerations, stopped)``: a step of ``first`` then the stopping brake
    ``max(-b, -v / T)`` (through the action map ``[acc_lo, acc_hi]`` when ``mapped``) until
    standstill; reference: ``failsafe.failsafe_accelerations`` with a ``StoppingBrake`` (the same
    scalar operations in the same order, so bit-identical)."""
    cap = max_frames + frames + 1
    xs = np.empty(cap)
    vs = np.empty(cap)
    accs = np.empty(cap // frames + 2)
    xs[0], vs[0] = x, v
    n, k = 0, 0
    a = first
    while True:
        accs[k] = a
        k += 1
        for _ in range(frames):
            if v > smax:
                a = min(a, 1.0 * (smax - v))
            elif v < smin:
                a = max(a, 1.0 * (smin - v))
            x = x + abs(v) * dt
            v = v + a * dt
            n += 1
            xs[n], vs[n] = x, v
        if not (abs(v) > standstill and n + frames <= max_frames):
            break
        a = max(-b, -v / T)
        if mapped:
            e = min(max((a - acc_lo) * 2.0 / (acc_hi - acc_lo) - 1.0, -1.0), 1.0)
            a = acc_lo + (e - (-1)) * (acc_hi - acc_lo) / (1 - (-1))
    return xs[: n + 1].copy(), vs[: n + 1].copy(), accs[:k].copy(), abs(v) <= standstill
