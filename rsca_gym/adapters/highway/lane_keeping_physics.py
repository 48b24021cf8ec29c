"""The residual of ``lane-keeping-v0``'s one step against the shield's model, as a function
(``LaneKeepingPhysics.residual``) written once for floats, Intervals, affine forms and Taylor
models: the world pose at the foot point s0, highway-env's RK4 step of its bicycle, the new foot
point on the exact sine centre line (unique in ``FOOT_WINDOW``), the new state and the preview
as the adapter computes them. ``lane_keeping_proof`` bounds it (see its docstring for the steps
and what the theorem assumes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ... import interval as iv
from ...affine import Affine
from ...interval import Interval, PiecewiseLinear
from ...taylor import Taylor2

__all__ = ["FOOT_WINDOW", "LaneKeepingPhysics"]

FOOT_WINDOW = 1.5  # m: the foot point lies within this of the base coordinate (|e_y| sin(max heading) < 1.3 m)


@dataclass(frozen=True)
class LaneKeepingPhysics:
    """Everything the residual depends on: speed v (m/s), period ts (s), the bicycle's
    parameters, the sine lane (amplitude a (m), pulsation w (rad/m), phase phi (rad)), the model
    (A, B, E) and the adapter's tables (curvature, arc, heading over the lane coordinate)."""

    v: float
    ts: float
    l_f: float
    l_r: float
    C_f: float
    C_r: float
    mass: float
    I_z: float
    a: float
    w: float
    phi: float
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    kappa: PiecewiseLinear
    arc: PiecewiseLinear
    s_of_arc: PiecewiseLinear
    heading: PiecewiseLinear

    @classmethod
    def from_env(cls, env, adapter) -> LaneKeepingPhysics:
        """Read them from a reset ``lane-keeping-v0`` and its ``HighwayLaneKeepingAdapter``."""
        u = env.unwrapped
        lane, veh = u.lane, u.vehicle
        if type(lane).__name__ != "SineLane":
            raise ValueError(f"the proof covers highway-env's SineLane, got {type(lane).__name__}")
        if not (np.allclose(lane.start, 0.0) and math.isclose(float(lane.heading), 0.0, abs_tol=0.0)):
            raise ValueError("the proof assumes the sine lane's base starts at the origin along +x")
        model = adapter.rk4_model(env)  # A, B, E replaced by the fit's where the proof needs it
        table = adapter.lane_table(env)
        from .lane_keeping import highway_vehicle_params  # (that module imports this one)

        p = highway_vehicle_params(type(veh))
        return cls(
            v=float(veh.speed),
            ts=float(model.ts),
            l_f=p.l_f,
            l_r=p.l_r,
            C_f=p.C_af,
            C_r=p.C_ar,
            mass=p.m,
            I_z=p.I_z,
            a=float(lane.amplitude),
            w=float(lane.pulsation),
            phi=float(lane.phase),
            A=np.array(model.A),
            B=np.array(model.B),
            E=np.array(model.E),
            kappa=PiecewiseLinear(table.s, table.kappa),
            arc=PiecewiseLinear(table.s, table.arc),
            s_of_arc=PiecewiseLinear(table.arc, table.s),
            heading=PiecewiseLinear(table.s, table.heading),
        )

    # ------------------------------------------------------------ the centre line y(s)
    def y(self, s):
        return self.a * iv.sin(self.w * s + self.phi)

    def dy(self, s):
        return (self.a * self.w) * iv.cos(self.w * s + self.phi)

    def ddy(self, s):
        return -(self.a * self.w * self.w) * iv.sin(self.w * s + self.phi)

    # ------------------------------------------------------------ one RK4 step of highway-env's bicycle
    def _deriv(self, th, vy, r, delta):
        v = self.v
        t_f = iv.arctan((vy + self.l_f * r) / v)
        t_r = iv.arctan((vy - self.l_r * r) / v)
        f_f = (2.0 * self.C_f) * (delta - t_f)
        f_r = (2.0 * self.C_r) * (0.0 - t_r)
        d_vy = (f_f + f_r) / self.mass - r * v
        d_r = (self.l_f * f_f - self.l_r * f_r) / self.I_z
        c, s = iv.cos(th), iv.sin(th)
        return v * c - vy * s, v * s + vy * c, r, d_vy, d_r

    def rk4_increments(self, th, vy, r, delta):
        """highway-env's RK4 step from heading th, lateral speed vy and yaw rate r (position at the
        origin): the increments (dx, dy, dth, dvy, dr), computed as increments (no cancellation)."""
        dt = self.ts
        k1 = self._deriv(th, vy, r, delta)
        k2 = self._deriv(th + k1[2] * (dt / 2), vy + k1[3] * (dt / 2), r + k1[4] * (dt / 2), delta)
        k3 = self._deriv(th + k2[2] * (dt / 2), vy + k2[3] * (dt / 2), r + k2[4] * (dt / 2), delta)
        k4 = self._deriv(th + k3[2] * dt, vy + k3[3] * dt, r + k3[4] * dt, delta)
        return [(a + 2.0 * b + 2.0 * c + d) * (dt / 6) for a, b, c, d in zip(k1, k2, k3, k4, strict=True)]

    # ------------------------------------------------------------ differences along the centre line
    def dy_step(self, s0, sig):
        """y(s0 + sig) - y(s0) = 2 a cos(w (s0 + sig/2) + phi) sin(w sig / 2), without cancellation."""
        return (2.0 * self.a) * iv.cos(self.w * (s0 + 0.5 * sig) + self.phi) * iv.sin((0.5 * self.w) * sig)

    def dyp_step(self, s0, sig):
        """y'(s0 + sig) - y'(s0) = -2 a w sin(w (s0 + sig/2) + phi) sin(w sig / 2)."""
        return (-2.0 * self.a * self.w) * iv.sin(self.w * (s0 + 0.5 * sig) + self.phi) * iv.sin((0.5 * self.w) * sig)

    # ------------------------------------------------------------ the foot point, relative to s0
    def _g(self, sig, qx, qy, s0):
        """(p1 - c(s0 + sig)) . c'(s0 + sig), with p1 - c(s0) = (qx, qy) in the lane's base frame."""
        return (qx - sig) + (qy - self.dy_step(s0, sig)) * self.dy(s0 + sig)

    def _g_sig(self, sig, qy, s0):
        s1 = s0 + sig
        yp = self.dy(s1)
        return -(yp.square() + 1.0 if isinstance(yp, Interval) else yp * yp + 1.0) + (
            qy - self.dy_step(s0, sig)
        ) * self.ddy(s1)

    def foot(self, qx, qy, s0):
        """The foot point s1 = s0 + sig of the car at p1 = c(s0) + (qx, qy): sig for floats by Newton,
        for Intervals by interval Newton on the window qx ± ``FOOT_WINDOW`` (unknown, i.e. the whole
        line, where g' < 0 is not proven there: then the zero in the window is not unique), with
        its gradient by the implicit-function theorem; for Affines by ``_foot_affine``."""
        if isinstance(qx, (Affine, Taylor2)):
            return self._foot_model(qx, qy, s0)
        if not isinstance(qx, Interval):
            sig = np.array(qx, dtype=float, copy=True)
            for _ in range(30):
                step = self._g(sig, qx, qy, s0) / self._g_sig(sig, qy, s0)
                sig = sig - step
                if np.all(np.abs(step) <= 1e-15 + 1e-13 * np.abs(sig)):
                    break
            return sig
        Qx, Qy, S0 = Interval(qx.lo, qx.hi), Interval(qy.lo, qy.hi), Interval(s0.lo, s0.hi)
        ok, S_lo, S_hi = self._foot_window(Qx, Qy, S0)
        inf = np.inf
        lo, hi = np.where(ok, S_lo, -inf), np.where(ok, S_hi, inf)
        if qx.glo is None:
            return Interval(lo, hi)
        # dsig = -(g_qx dqx + g_qy dqy + g_s0 ds0) / g_sig over the enclosures (implicit-function theorem):
        # g_qx = 1, g_qy = y'(s1), g_s0 = -(y'(s1) - y'(s0)) y'(s1) + (qy - dy) y''(s1)
        Sg = Interval(S_lo, S_hi)
        S1 = S0 + Sg
        yp1 = self.dy(S1)
        g_s0 = -(self.dyp_step(S0, Sg) * yp1) + (Qy - self.dy_step(S0, Sg)) * self.ddy(S1)
        inv = -(self._g_sig(Sg, Qy, S0).reciprocal())
        parts = [(inv, qx), (inv * yp1, qy), (inv * g_s0, s0)]
        g_lo, g_hi = np.zeros_like(qx.glo), np.zeros_like(qx.ghi)
        for f, z in parts:
            a_lo, a_hi = iv._mul_bounds(f.lo[:, None], f.hi[:, None], z.glo, z.ghi)
            g_lo, g_hi = iv._down(g_lo + a_lo), iv._up(g_hi + a_hi)
        g_lo, g_hi = np.where(ok[:, None], g_lo, -inf), np.where(ok[:, None], g_hi, inf)
        return Interval(lo, hi, g_lo, g_hi)

    def _foot_window(self, Qx: Interval, Qy: Interval, S0: Interval) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ok, lo, hi)``: where g' < 0 is proven on the window Qx ± ``FOOT_WINDOW`` (so the
        zero there is unique) and an interval-Newton enclosure [lo, hi] of that zero."""
        W = Interval(Qx.lo - FOOT_WINDOW, Qx.hi + FOOT_WINDOW)
        ok = self._g_sig(W, Qy, S0).hi < 0.0
        S_lo, S_hi = W.lo.copy(), W.hi.copy()
        for _ in range(40):
            m = 0.5 * (S_lo + S_hi)
            M = Interval(m, m)
            N = M - self._g(M, Qx, Qy, S0) / self._g_sig(Interval(S_lo, S_hi), Qy, S0)
            new_lo, new_hi = np.maximum(S_lo, N.lo), np.minimum(S_hi, N.hi)
            ok &= new_lo <= new_hi  # an empty intersection: no zero in the window
            new_lo, new_hi = np.where(ok, new_lo, S_lo), np.where(ok, new_hi, S_hi)
            shrunk = np.all(new_hi - new_lo >= 0.999 * (S_hi - S_lo))
            S_lo, S_hi = new_lo, new_hi
            if shrunk:
                break
        return ok, S_lo, S_hi

    def _foot_model(self, qx, qy, s0):
        """The foot point's offset sig as an Affine or a Taylor2 (of qx's kind): a polynomial
        sig_p from chord-Newton steps on g (slope g' at the centre) from the float zero at the
        centre, taken exactly (its remainder dropped: it is a function defined by its
        coefficients), once for an Affine and twice for a Taylor2 (each step gains an order);
        then the error |sig - sig_p| <= max|g(sig_p)| / min|g'| (the mean-value theorem between the
        true zero and sig_p, g' enclosed by intervals over the hull of both, g(sig_p) bounded in
        the model's own arithmetic, so it is of the model's remainder order)."""
        kind = type(qx)
        Qx, Qy, S0 = qx.interval(), qy.interval(), s0.interval()
        ok, S_lo, S_hi = self._foot_window(Qx, Qy, S0)
        sig0 = self.foot(qx.c, qy.c, s0.c)  # the float zero at the centre (a guess: rigour below)
        slope = self._g_sig(sig0, qy.c, s0.c)
        poly = kind.constant(sig0, qx)
        for _ in range(1 if kind is Affine else 2):
            step = poly - self._g(poly, qx, qy, s0) / slope
            poly = Affine(step.c, step.a, np.zeros_like(step.c)) if kind is Affine else step.exact()
        g_lo, g_hi = self._g(poly, qx, qy, s0).bounds()
        g_max = np.maximum(np.abs(g_lo), np.abs(g_hi))
        p_lo, p_hi = poly.bounds()
        hull = Interval(np.minimum(S_lo, p_lo), np.maximum(S_hi, p_hi))
        gs = self._g_sig(hull, Qy, S0)
        ok &= gs.hi < 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            err = iv._up(g_max / iv._down(-gs.hi))
        err = np.where(ok, err, np.inf)
        if kind is Affine:
            return Affine(poly.c, poly.a, err)
        return Taylor2(poly.c, poly.L, poly.Q, err)

    # ------------------------------------------------------------ the preview
    def preview0(self, s0):
        """The first preview entry (rad/s) exactly as ``LaneTable.preview(s0, v, ts, 1)``."""
        arc0 = self.arc(s0)
        h0 = self.heading(self.s_of_arc(arc0))
        h1 = self.heading(self.s_of_arc(arc0 + self.v * self.ts))
        return (h1 - h0) / self.ts

    # ------------------------------------------------------------ the residual
    def residual(self, e_y, de_y, e_psi, de_psi, u, s0):
        """d = x_{k+1} - (A x + B u + E psi) (4 values) for state x, steering u (rad) and foot point s0 (m).

        Computed in the frame of the centre line at s0 (origin c(s0), x along its tangent), where
        every quantity is small: highway-env's step is invariant under rotating and translating the
        world, and the differences along the centre line use product formulas, so the interval
        enclosures keep the cancellations a world-frame computation would lose."""
        v = self.v
        yp0 = self.dy(s0)
        q0 = iv.sqrt((yp0.square() if isinstance(yp0, Interval) else yp0 * yp0) + 1.0)
        vy = (de_y - v * iv.sin(e_psi)) / iv.cos(e_psi)
        kap0 = self.kappa(s0)
        dX, dY, dth, dvy, dr = self.rk4_increments(e_psi, vy, de_psi + v * kap0, u)
        X1, Y1 = dX, e_y + dY  # the car after the step, in the frame at s0
        qx, qy = (X1 - Y1 * yp0) / q0, (X1 * yp0 + Y1) / q0  # the same in the lane's base frame
        sig = self.foot(qx, qy, s0)
        s1 = s0 + sig
        yp1 = self.dy(s1)
        q1 = iv.sqrt((yp1.square() if isinstance(yp1, Interval) else yp1 * yp1) + 1.0)
        ey1 = (qy - self.dy_step(s0, sig)) * q1  # the normal offset, by the foot condition
        # the lane's heading change from s0 to s1: arctan(y1') - arctan(y0') = arctan(dy' / (1 + y0' y1'))
        ep1 = (e_psi + dth) - iv.arctan(self.dyp_step(s0, sig) / (yp0 * yp1 + 1.0))
        dey1 = v * iv.sin(ep1) + (vy + dvy) * iv.cos(ep1)
        dep1 = (de_psi + dr) - v * (self.kappa(s1) - kap0)
        psi = self.preview0(s0)
        x, x1 = (e_y, de_y, e_psi, de_psi), (ey1, dey1, ep1, dep1)
        out = []
        for i in range(4):
            pred = self.B[i, 0] * u + self.E[i, 0] * psi
            for j in range(4):
                if self.A[i, j] != 0.0:
                    pred = pred + self.A[i, j] * x[j]
            out.append(x1[i] - pred)
        return out
