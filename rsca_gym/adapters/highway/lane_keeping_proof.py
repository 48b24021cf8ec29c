"""The disturbance box of ``lane-keeping-v0`` proven, not sampled (issue 30).

The shield's residual ``d = x_{k+1} - (A x_k + B u_k + E psi_k)`` is a known function of the
state x (in the shield's X), the steering u (in U) and the car's place s0 on the lane: highway-env
advances its ``BicycleVehicle`` by one RK4 step per action (``simulation_frequency ==
policy_frequency``, which the adapter requires), and the adapter measures the state in lane
coordinates and previews psi with its ``LaneTable``. ``residual`` below is that function, written
once for floats and for intervals (``rsca_gym.interval``):

1. the world pose from x at the foot point s0 (on the exact sine centre line ``y = a sin(w s + phi)``
   of the lane's straight base): p = c(s0) + e_y n(s0), heading h(s0) + e_psi,
   ``v_y = (de_y - v sin e_psi) / cos e_psi``, ``r = de_psi + v kappa(s0)`` (kappa from the table,
   as the adapter measures it);
2. highway-env's RK4 step of its bicycle equations (arctan slip, ``f_y = 2 C (delta - theta)``);
3. the new foot point: the unique zero of ``g(s) = (p - c(s)) . c'(s)`` within ``FOOT_WINDOW`` of
   the new p's base coordinate (``g' < 0`` on the window is checked over each box, so the zero is
   unique there; interval Newton encloses it; its gradient follows the implicit-function theorem);
4. the new state as ``state()`` reads it, and the preview entry as ``LaneTable.preview`` computes
   it (the table interpolants as piecewise-linear functions, ``interval.PiecewiseLinear``).

``compute_proven_box`` bounds every component of d over X x U x (every foot point an episode
reaches) by branch and bound (``rsca_gym.bound``) on second-order Taylor models with a proven
remainder (``rsca_gym.taylor``; ``FORM``): the residual is a difference of nearly equal terms whose
second-order parts cancel too, which interval gradients (10-100x loose through the four RK4
stages) and affine forms (each product's second-order part bounded on its own) cannot keep. What
the theorem assumes, stated:

- libm's sin, cos and arctan within ``interval.LIBM_ULPS`` ulps (glibc documents 1-2);
- the adapter's foot point is the zero in the window (it polishes Newton on the lane's own
  functions; ``tests/test_proven_box.py`` checks both against 30-digit mpmath);
- ``IMPLEMENTATION_ALLOWANCE`` covers the rounding of highway-env's and the adapter's float
  arithmetic against the real-number function bounded here (it is ~1e6 times their size).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ... import interval as iv
from ...affine import Affine
from ...bound import ProvenBound, box_vertices, prove_max_abs
from ...interval import Interval, PiecewiseLinear
from ...model_fit import minimax_rows
from ...taylor import Taylor2

__all__ = [
    "FOOT_WINDOW",
    "FORM",
    "IMPLEMENTATION_ALLOWANCE",
    "REL_TOL",
    "LaneKeepingPhysics",
    "ProofError",
    "ProvenBox",
    "certificate_key",
    "check_certificate",
    "compute_proven_box",
    "conformance",
    "fit_minimax_model",
    "proof_domain",
    "proven_box",
]

FOOT_WINDOW = 1.5  # m: the foot point lies within this of the base coordinate (|e_y| sin(max heading) < 1.3 m)
IMPLEMENTATION_ALLOWANCE = 1e-9  # added to every component of the proven bound (float rounding)
REL_TOL = 0.1  # the branch and bound stops when the bound is within 10 % of the largest value found
FORM = "taylor2"  # the enclosures the branch and bound runs on (``bound.prove_max_abs``'s ``form``)
BATCH = 4096  # boxes per evaluation (a Taylor2 over 4,096 boxes holds 36 x 4,096 floats per value)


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


# ---------------------------------------------------------------- the model that minimises the bound
def fit_minimax_model(phys: LaneKeepingPhysics, lo: np.ndarray, hi: np.ndarray, seed: int = 0):
    """``(A, B, E, worst)``: per state component, the row [A_i B_i E_i] minimising the largest
    |residual_i| over sample points of the box ``[lo, hi]`` ((6,): x, u, s0): its 64 vertex
    combinations of (x, u) at every metre of s0, and 20,000 uniform points. One LP per row
    (``model_fit.minimax_rows``). The fit is only a choice of model: the bound is then proven for
    it over the box."""
    corners = box_vertices(lo[:5], hi[:5])
    s_grid = np.arange(math.floor(lo[5]), math.ceil(hi[5]) + 1.0)
    s_grid = np.clip(s_grid, lo[5], hi[5])
    pts = np.c_[np.repeat(corners, s_grid.size, 0), np.tile(s_grid, corners.shape[0])]
    rng = np.random.default_rng(seed)
    pts = np.r_[pts, rng.uniform(lo, hi, (20_000, 6))]
    d = np.array(phys.residual(*pts.T)).T
    feats = np.c_[pts[:, :5], phys.preview0(pts[:, 5])]  # x, u, psi
    x1 = d + feats @ np.c_[phys.A, phys.B, phys.E].T  # the next state itself
    rows, worst = minimax_rows(feats, x1)
    return rows[:, :4], rows[:, 4:5], rows[:, 5:6], worst


# ---------------------------------------------------------------- conformance with highway-env
CONFORMANCE_TOL = 1e-9  # largest |formula - highway-env| accepted per component


def conformance(
    env, adapter, phys: LaneKeepingPhysics, lo: np.ndarray, hi: np.ndarray, n: int = 64, seed: int = 0
) -> float:
    """Largest difference between ``phys``'s next state and highway-env's own step (a private
    copy of the env), over ``n`` random (x, u, s0) of the box: the residual bounded is the
    simulator's, not a transcription with a slip in it. Also checks that the adapter's foot
    point lies in the window the uniqueness argument covers."""
    import copy

    sim = copy.deepcopy(env.unwrapped)
    lane, veh = sim.lane, sim.vehicle
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(n):
        z = rng.uniform(lo, hi)
        x, u, s0 = z[:4], z[4], z[5]
        h = float(lane.heading_at(s0))
        c = lane.position(s0, 0.0)
        veh.position = np.array([c[0] - x[0] * math.sin(h), c[1] + x[0] * math.cos(h)])
        veh.heading = h + x[2]
        veh.lateral_speed = (x[1] - veh.speed * math.sin(x[2])) / math.cos(x[2])
        veh.yaw_rate = x[3] + veh.speed * adapter.lane_table(sim).curvature(s0)
        xs = adapter.state(sim)
        s_code = adapter._foot_point(sim)[0]
        sim.step(adapter.to_action(np.array([u])))
        x1 = adapter.state(sim)
        s1_code = adapter._foot_point(sim)[0]
        px1 = float(sim.vehicle.position[0])
        if abs(s1_code - px1) > FOOT_WINDOW:
            raise ProofError(f"the adapter's foot point {s1_code:.4f} m is outside the window around {px1:.4f} m")
        d = np.array(phys.residual(*[np.array([t]) for t in (*xs, u, s_code)])).ravel()
        pred = (
            phys.A @ xs
            + phys.B[:, 0] * u
            + phys.E[:, 0] * float(adapter.lane_table(sim).preview(s_code, float(veh.speed), phys.ts, 1)[0])
        )
        worst = max(worst, float(np.max(np.abs(x1 - pred - d))))
    return worst


class ProofError(RuntimeError):
    """The proof cannot be made or trusted (the residual function does not match highway-env)."""


# ---------------------------------------------------------------- the certificate
PROOF_VERSION = 2
_SOURCES = ("interval.py", "affine.py", "taylor.py", "bound.py", "adapters/highway/lane_keeping_proof.py")


@dataclass(frozen=True)
class ProvenBox:
    """A certificate: for every x in X, u in U and foot point s0 in ``s_range`` (m),
    |x_{k+1} - (A x + B u + E psi_k)| <= ``bound`` (half-widths (4,), allowance included).

    ``A, B, E``: the model it is proven for (the minimax fit); ``fit_worst``: that fit's largest
    residual on its samples; ``attained`` (4,): the largest |d_i| found at points of the box
    (``argmax`` (4, 6): x, u, s0), so ``bound / attained`` is how close the proof is; ``boxes``,
    ``seconds``, ``converged``: the branch and bound's record."""

    bound: np.ndarray
    attained: np.ndarray
    argmax: np.ndarray
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    fit_worst: np.ndarray
    s_range: np.ndarray
    boxes: int
    seconds: float
    converged: bool

    def to_json(self, inputs: dict) -> str:
        from ...design_cache import canonical

        body = {f: canonical(getattr(self, f)) for f in self.__dataclass_fields__}
        return json.dumps({"inputs": canonical(inputs), "certificate": body}, sort_keys=True, indent=1)

    @classmethod
    def from_json(cls, text: str) -> tuple[ProvenBox, dict]:
        data = json.loads(text)
        body = data["certificate"]
        vals = {}
        for f, kind in cls.__annotations__.items():
            v = body[f]
            if kind == "np.ndarray":
                vals[f] = np.array([float.fromhex(t) for t in v["data"]]).reshape(v["shape"])
            elif kind == "int":
                vals[f] = int(v)
            elif kind == "float":
                vals[f] = float.fromhex(v["f"])
            else:
                vals[f] = bool(v)
        return cls(**vals), {"inputs": data["inputs"]}


@functools.lru_cache(maxsize=1)
def _source_digest() -> str:
    """The proof's source text, hashed once per process (it cannot change under a running one)."""
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for rel in _SOURCES:
        h.update((root / rel).read_bytes())
    return h.hexdigest()[:32]


def _array_digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:32]


def proof_domain(env, adapter) -> tuple[np.ndarray, np.ndarray]:
    """The box ``(lo, hi)`` ((6,): x, u, s0) the proof covers: the shield's X and U, and every foot
    point an episode reaches (from ``start_s`` on, up to 1.25 v ts per step for ``max_steps`` + 1
    steps, 1 m either side)."""
    X, U = adapter.shield_boxes(env)
    reach = 1.25 * float(env.unwrapped.vehicle.speed) * adapter.policy_period(env) * (adapter.max_steps + 1)
    s_lo, s_hi = adapter.start_s[0] - 1.0, adapter.start_s[1] + reach + 1.0
    return np.r_[X.lb, U.lb, s_lo], np.r_[X.ub, U.ub, s_hi]


def proof_inputs(env, adapter, phys: LaneKeepingPhysics, rel_tol: float = REL_TOL) -> dict:
    """Everything the certificate depends on (its cache key): the vehicle, speed, period, lane,
    the adapter's tables (digest), the domain, the tolerance, highway-env's version, and a
    digest of the source of the proof (this module, ``interval``, ``bound``)."""
    import highway_env

    lo, hi = proof_domain(env, adapter)
    scalars = {f: getattr(phys, f) for f in ("v", "ts", "l_f", "l_r", "C_f", "C_r", "mass", "I_z", "a", "w", "phi")}
    t = adapter.lane_table(env)
    return {
        "what": "lane-keeping-v0 residual bound",
        "version": PROOF_VERSION,
        "source": _source_digest(),
        "highway_env": str(highway_env.__version__),
        "physics": scalars,
        "rk4_model": [phys.A, phys.B, phys.E],
        "tables": _array_digest(t.s, t.kappa, t.arc, t.heading),
        "domain": [lo, hi],
        "rel_tol": float(rel_tol),
        "form": FORM,
        "allowance": IMPLEMENTATION_ALLOWANCE,
    }


SLICE = 3.0  # m of lane per branch-and-bound task (5-30 s each at REL_TOL on this machine)


def known_values(
    phys: LaneKeepingPhysics, lo: np.ndarray, hi: np.ndarray, n_s: int = 1241, starts: int = 4, n_random: int = 2000
) -> tuple[np.ndarray, np.ndarray]:
    """``(values (4,), points (4, 6))``: residual values |d_i| attained in the box ``[lo, hi]``
    ((6,): x, u, s0), found before the branch and bound so that its boxes close against them from
    the start. Candidates: the 32 vertices of X x U at ``n_s`` foot points and ``n_random``
    uniform points (seed 0); each output's ``starts`` best of either kind are polished by
    L-BFGS-B (the maxima lie inside X x U in de_y, de_psi and u, where the vertices' local
    maxima do not lead). Only lower bounds: the proven bound does not depend on them, only how
    soon boxes close."""
    from scipy.optimize import minimize

    corners = box_vertices(lo[:5], hi[:5])
    s_grid = np.linspace(lo[5], hi[5], n_s)
    grid = np.c_[np.repeat(corners, s_grid.size, 0), np.tile(s_grid, corners.shape[0])]
    rand = np.random.default_rng(0).uniform(lo, hi, (n_random, 6))
    vals, pts = np.zeros(4), np.zeros((4, 6))
    scale = np.where(hi > lo, hi - lo, 1.0)

    def value(z: np.ndarray, i: int) -> float:
        return abs(float(np.asarray(phys.residual(*[np.array([c]) for c in z])[i]).ravel()[0]))

    for seeds in (grid, rand):
        at = np.abs(np.array(phys.residual(*seeds.T))).T  # (k, 4)
        for i in range(4):
            for k in np.argsort(-at[:, i], kind="stable")[:starts]:
                if at[k, i] > vals[i]:
                    vals[i], pts[i] = at[k, i], seeds[k]
                r = minimize(
                    lambda t, i=i: -value(lo + t * scale, i),
                    (seeds[k] - lo) / scale,
                    method="L-BFGS-B",
                    bounds=[(0.0, 1.0)] * 6,
                )
                z = np.clip(lo + np.asarray(r.x) * scale, lo, hi)
                if value(z, i) > vals[i]:
                    vals[i], pts[i] = value(z, i), z
    return vals, pts


def _prove_slice(args) -> ProvenBound:
    """One task: the bound over a slice ``[lo, hi]`` of the lane. Its boxes close against the
    values ``known`` found along the whole lane and those ``known_values`` finds in the slice
    (whose points are evaluated first, so the slice's best value starts near its maximum: found
    only late, depth first, it would leave the early boxes split to a tolerance several times
    finer than ``rel_tol``)."""
    phys, lo, hi, rel_tol, max_boxes, known = args
    cuts = np.array([2, 2, 2, 2, 2, max(1, math.ceil((hi[5] - lo[5]) / 1.5))])
    _, local_pts = known_values(phys, lo, hi, n_s=13)
    return prove_max_abs(
        phys.residual,
        lo,
        hi,
        rel_tol=rel_tol,
        max_boxes=max_boxes,
        initial_splits=cuts,
        seed_points=local_pts,
        known_lower=known,
        form=FORM,
        batch=BATCH,
    )


def _slice_record(task_key: str, r: ProvenBound) -> str:
    """One line of the resume file: a slice's result under the digest of its task, checksummed."""
    body = {"task": task_key, **{f: [float(t).hex() for t in np.ravel(getattr(r, f))] for f in ("upper", "lower")}}
    body.update(argmax=[float(t).hex() for t in r.argmax.ravel()], boxes=r.boxes, converged=r.converged)
    body["seconds"] = float(r.seconds).hex()
    text = json.dumps(body, sort_keys=True)
    return json.dumps({"body": body, "sha256": hashlib.sha256(text.encode()).hexdigest()})


def _read_records(path: Path | None) -> dict[str, ProvenBound]:
    """The intact lines of a resume file (a line that does not parse or whose checksum fails is
    skipped: that slice is proven again)."""
    out: dict[str, ProvenBound] = {}
    if path is None or not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
            body = rec["body"]
            if hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest() != rec["sha256"]:
                continue
            arr = {f: np.array([float.fromhex(t) for t in body[f]]) for f in ("upper", "lower", "argmax")}
            out[body["task"]] = ProvenBound(
                arr["upper"],
                arr["lower"],
                arr["argmax"].reshape(arr["lower"].size, -1),
                int(body["boxes"]),
                bool(body["converged"]),
                float.fromhex(body["seconds"]),
            )
        except (ValueError, KeyError, TypeError):
            continue
    return out


def compute_proven_box(
    env,
    adapter,
    *,
    rel_tol: float = REL_TOL,
    max_boxes: int = 20_000_000,
    workers: int = 1,
    progress=None,
    resume: Path | None = None,
) -> ProvenBox:
    """Fit the minimax model, check the residual function against highway-env, and prove the
    bound by branch and bound over ``proof_domain`` (about 12 minutes on 2 workers): the lane is cut into slices of
    ``SLICE`` m, proven by ``workers`` processes (each slice closes boxes against the values
    ``known_values`` finds along the whole lane; ``max_boxes`` is each slice's budget), and the
    bound is the largest of theirs. ``progress(done, slices, boxes, upper)`` after every slice.
    ``resume``: a file where each finished slice is recorded (keyed by everything its result
    depends on, checksummed), so that a stopped run goes on where it was."""
    from ... import design_cache

    t0 = time.perf_counter()
    rk4 = LaneKeepingPhysics.from_env(env, adapter)
    lo, hi = proof_domain(env, adapter)
    err = conformance(env, adapter, rk4, lo, hi)
    if err > CONFORMANCE_TOL:
        raise ProofError(f"the residual function differs from highway-env's step by {err:.3g} (> {CONFORMANCE_TOL:g})")
    A, B, E, worst = fit_minimax_model(rk4, lo, hi)
    phys = replace(rk4, A=A, B=B, E=E)
    known, known_arg = known_values(phys, lo, hi)
    setup = time.perf_counter() - t0
    n = max(1, math.ceil((hi[5] - lo[5]) / SLICE))
    edges = np.linspace(lo[5], hi[5], n + 1)
    base = design_cache.cache_key(proof_inputs(env, adapter, rk4, rel_tol))
    tasks, keys = [], []
    for i in range(n):
        s_lo, s_hi = lo.copy(), hi.copy()
        s_lo[5], s_hi[5] = edges[i], edges[i + 1]
        tasks.append((phys, s_lo, s_hi, rel_tol, max_boxes, known))
        keys.append(f"{base}:{_array_digest(s_lo, s_hi, known, A, B, E, np.array([rel_tol, max_boxes]))}")
    results: dict[int, ProvenBound] = {}
    done = _read_records(resume)
    for i, k in enumerate(keys):
        if k in done:
            results[i] = done[k]
    todo = [i for i in range(n) if i not in results]

    def finished(i: int, r: ProvenBound) -> None:
        results[i] = r
        if resume is not None:
            with open(resume, "a") as fh:
                fh.write(_slice_record(keys[i], r) + "\n")
        if progress is not None:
            up = np.max([q.upper for q in results.values()], axis=0)
            progress(len(results), n, sum(q.boxes for q in results.values()), up)

    if workers == 1:
        for i in todo:
            finished(i, _prove_slice(tasks[i]))
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=workers) as pool:
            futs = {pool.submit(_prove_slice, tasks[i]): i for i in todo}
            for f in as_completed(futs):
                finished(futs[f], f.result())
    ordered = [results[i] for i in range(n)]
    upper = np.max([r.upper for r in ordered], axis=0)
    lower, argmax = known.copy(), known_arg.copy()
    for r in ordered:
        better = r.lower > lower
        lower[better], argmax[better] = r.lower[better], r.argmax[better]
    return ProvenBox(
        bound=upper + IMPLEMENTATION_ALLOWANCE,
        attained=lower,
        argmax=argmax,
        A=A,
        B=B,
        E=E,
        fit_worst=worst,
        s_range=np.array([lo[5], hi[5]]),
        boxes=int(sum(r.boxes for r in ordered)),
        seconds=setup + float(sum(r.seconds for r in ordered)),  # slices' times summed (a resumed run's too)
        converged=all(r.converged for r in ordered),
    )


def check_certificate(cert: ProvenBox, env, adapter) -> None:
    """Re-check a stored certificate (raises ``ProofError``): its model reproduces the values it
    claims to attain, no residual at the box's vertices and 2,000 random points exceeds its
    bound, and the residual function still matches this highway-env's step."""
    rk4 = LaneKeepingPhysics.from_env(env, adapter)
    lo, hi = proof_domain(env, adapter)
    phys = replace(rk4, A=cert.A, B=cert.B, E=cert.E)
    if not (np.all(np.isfinite(cert.bound)) and cert.bound.shape == (4,) and cert.converged):
        raise ProofError("the certificate's bound is not a converged finite (4,) box")
    at = np.abs(np.array(phys.residual(*cert.argmax.T)))
    got = at[np.arange(4), np.arange(4)]
    if not np.allclose(got, cert.attained, rtol=1e-9, atol=1e-15):
        raise ProofError(f"the certificate's model attains {got}, not the recorded {cert.attained}")
    rng = np.random.default_rng(12345)
    corners = box_vertices(lo[:5], hi[:5])
    pts = np.r_[np.c_[corners, rng.uniform(lo[5], hi[5], corners.shape[0])], rng.uniform(lo, hi, (2000, 6))]
    d = np.abs(np.array(phys.residual(*pts.T))).max(axis=1)
    if np.any(d > cert.bound):
        raise ProofError(f"a residual {d} exceeds the certificate's bound {cert.bound}")
    err = conformance(env, adapter, rk4, lo, hi, n=16, seed=7)
    if err > CONFORMANCE_TOL:
        raise ProofError(f"the residual function differs from this highway-env's step by {err:.3g}")


SHIPPED = Path(__file__).with_name("certificates")


def certificate_key(env, adapter) -> tuple[dict, str]:
    """``(inputs, key)``: everything the certificate for this env and adapter depends on, and its
    cache key (``design_cache.cache_key`` of the inputs)."""
    from ... import design_cache

    inputs = proof_inputs(env, adapter, LaneKeepingPhysics.from_env(env, adapter))
    return inputs, design_cache.cache_key(inputs)


def proven_box(env, adapter, *, progress: bool = True, inputs_key: tuple[dict, str] | None = None) -> ProvenBox:
    """The certificate for this env and adapter: shipped with the package, else from the user's
    cache (``design_cache.cache_dir() / "proofs"``), else computed (about 20 minutes on one process, with a progress
    bar) and stored there. Any entry is used only if its inputs equal these exactly and it
    passes ``check_certificate``; otherwise one warning and a rebuild. ``inputs_key``: what
    ``certificate_key`` gives, if the caller has it already."""
    from ... import design_cache

    inputs, key = certificate_key(env, adapter) if inputs_key is None else inputs_key
    name = f"lane_keeping_{key}.json"

    def decode(data: bytes):
        return ProvenBox.from_json(data.decode())

    def check(cert: ProvenBox, meta: dict) -> None:
        check_certificate(cert, env, adapter)

    for folder in (SHIPPED, design_cache.cache_dir() / "proofs"):
        cert = design_cache.load(folder / name, inputs, decode, check)
        if cert is not None:
            return cert
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(desc="proving D for lane-keeping-v0 (once per configuration)", unit=" slices", mininterval=1.0)

    def tick(done, slices, boxes, upper):
        if bar is not None:
            bar.total, bar.n = slices, done
            bar.set_postfix_str(f"{boxes:,d} boxes, D <= " + np.array2string(upper, precision=4), refresh=False)
            bar.refresh()

    try:
        cert = compute_proven_box(env, adapter, progress=tick)
    finally:
        if bar is not None:
            bar.close()
    if not cert.converged:
        raise ProofError(f"the bound did not converge within the box budget: {cert.bound}")
    design_cache.store(design_cache.cache_dir() / "proofs" / name, cert.to_json(inputs).encode())
    return cert
