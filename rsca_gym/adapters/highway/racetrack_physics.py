"""The residual of ``racetrack-v0``'s one step against the shield's model, as a function
(``RacetrackPhysics.residual``) written once for floats and Taylor models (``rsca_gym.taylor``),
for the proof that bounds it (``racetrack_proof``; ``docs/racetrack_proof_design.md``).

**The domain.** A state the adapter can read is ``(s, e_y, e_psi)`` from ``Track.project``: the
foot point on segment i of the centre polyline at parameter t, unclamped (``0 <= t <= seg_i``,
the pose ``p = v_i + t u_i + e_y n_i``), or clamped on the *outside* of a vertex, where every
pose ``v_{i+1} + e_y n_i + tau u_i`` with ``0 <= tau <= -e_y tan(theta_i)`` (theta_i the turn at
that vertex) reads as the same ``(s_{i+1}, e_y)``: the pose is not fixed by the reading there.
(``project`` takes the nearest vertex j, then the nearer of segments j-1 and j, the first on a
tie. Segment i clamped at its end wins only with j = i+1 and segment i+1's own parameter <= 0,
which is ``tau cos theta_i + e_y sin theta_i <= 0``. Both segments at a fan's vertex are at the
same distance from its poses, so the float comparison may pick either: the same poses are read
on segment i+1 clamped at its start, with ``e_y`` across u_{i+1}.) So the proof's variables are
``(e_y, e~_psi, u~, r, code)``: ``code = 3 i + kind`` names the *cell*, a constant per box that is
never cut: kind 0 segment i's span (r = t), 1 the fan at its end (r = tau >= 0), 2 the fan at
its start (r = tau <= 0, the tie's reading), fans with e_y on the outside only and |tau| up to
``e_max tan|theta|`` (a rectangle around the triangle: a superset, so sound). i is an index into
the track extended by one lap on either side (unwrapped s).

**The step.** The pose in the frame of segment i (along u_i, across n_i): ``q = (r + [kind 1]
seg_i, e_y)``, heading ``phi = H(s) - h_i + e_psi`` with ``H`` the track's ``heading_at`` and
``h_i`` the segment's heading; the preview entries exactly as ``Track.heading_rates`` computes
them (its two passes); then highway-env's F Euler frames of its kinematic ``Vehicle`` with
``beta`` held (the position with the heading before the frame's turn).

**The new reading.** For floats, ``Track.project``'s own rule (nearest vertex, then the better
segment of two, the first on a tie). For Taylor models, every (segment, clamp) that can be the
choice for some pose in the box (``_candidates``: conditions on ranges kept within ``_TOL``, far
above float rounding; the ranges sharpened by the Taylor models of the differences that decide,
``_sharpen``), and the residual's model is the mean of the candidates' polynomials with the
remainder ``max_k |F_k - mean|``, so it holds whichever is chosen, across the projection's real
jumps on a vertex's inside too. The search window of ``project`` (``WINDOW`` m around the last
s) is covered: every vertex outside the local range must be proven farther than one inside it,
else the box's enclosure is unknown (and the box is cut).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ... import interval as iv
from ...interval import PiecewiseLinear
from ...taylor import Taylor2

__all__ = ["LOCAL", "WINDOW", "RacetrackPhysics"]

WINDOW = 25.0  # m: ``Track.project``'s search window around the last s (the adapter's default)
LOCAL = (-40, 80)  # vertex offsets from the start vertex searched for the new foot point
_TOL = 1e-9  # m: candidates are kept where their condition holds within this (float rounding is ~1e-14)


def _take(x, rows: np.ndarray):
    """The boxes ``rows`` of a Taylor model (or of a float array)."""
    if isinstance(x, Taylor2):
        return Taylor2(x.c[rows], x.L[:, rows], x.Q[:, :, rows], x.e[rows])
    return np.asarray(x)[rows]


def _code(x) -> np.ndarray:
    """The cell codes of a variable (the centre of a Taylor model's degenerate range)."""
    c = x.c if isinstance(x, Taylor2) else np.asarray(x, dtype=float)
    return np.rint(c).astype(np.int64)


def _cell(code) -> tuple[np.ndarray, np.ndarray]:
    """``(i, kind)`` of cell codes ``3 i + kind`` (kind 0: the span, 1: the fan at the end, 2: at the start)."""
    return np.divmod(_code(code), 3)


@dataclass(frozen=True)
class RacetrackPhysics:
    """Everything the residual depends on: speed v (m/s), policy period ts and frame dt (s),
    frames per action, the car's half length (m), the steady-cornering gains ``X1 = X_psi[1]``
    and ``U1 = U_psi``, the model (A (2, 2), B (2, 1), E (2, 1)), and the track extended by a lap
    either side: vertices ``vx, vy``, unit directions ``ux, uy``, segment lengths ``seg``, arc
    lengths ``sv`` and headings ``hs`` (unwrapped), the tables H (heading) and kappa over s, the
    lap's vertex count ``K`` and the project window's half width in vertices ``half``."""

    v: float
    ts: float
    dt: float
    frames: int
    half_length: float
    X1: float
    U1: float
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    seg: np.ndarray
    sv: np.ndarray
    hs: np.ndarray
    H: PiecewiseLinear
    kappa: PiecewiseLinear
    K: int
    half: int
    length: float

    @classmethod
    def from_env(cls, env, adapter, model=None) -> RacetrackPhysics:
        """From a reset ``racetrack-v0`` and its bound ``HighwayRacetrackAdapter``; ``model`` (A, B,
        E) instead of the adapter's model in force (a refit)."""
        if adapter.track is None:
            raise ValueError("the adapter is not bound to an env: reset the wrapped env first")
        tr = adapter.track
        u = env.unwrapped
        if model is None:
            m = adapter.model(env)
            model = (m.A, m.B, m.E)
        A, B, E = model
        K = tr.x.size
        idx = np.arange(-K, 2 * K)
        mod, lap = idx % K, idx // K
        seg, d = tr._seg, tr._dir
        sv = tr.s[mod] + lap * tr.length
        hs = tr.heading[mod] + lap * tr.turn
        s_mid = sv + 0.5 * seg[mod]
        return cls(
            v=float(u.vehicle.speed),
            ts=float(adapter.policy_period(env)),
            dt=1.0 / float(u.config["simulation_frequency"]),
            frames=int(adapter.frames(env)),
            half_length=float(type(u.vehicle).LENGTH) / 2.0,
            X1=float(adapter._X_psi[1]),
            U1=float(adapter._U_psi),
            A=np.array(A, dtype=float),
            B=np.array(B, dtype=float),
            E=np.array(E, dtype=float),
            vx=tr.x[mod].copy(),
            vy=tr.y[mod].copy(),
            ux=d[mod, 0].copy(),
            uy=d[mod, 1].copy(),
            seg=seg[mod].copy(),
            sv=sv,
            hs=hs,
            H=PiecewiseLinear(s_mid, hs),
            kappa=PiecewiseLinear(s_mid, tr.kappa[mod]),
            K=K,
            half=int(WINDOW / (tr.length / K)),
            length=float(tr.length),
        )

    # ------------------------------------------------------------ the domain
    def index(self, s: float) -> int:
        """The extended index of the segment holding arc length ``s`` (m, one lap either side)."""
        return int(np.searchsorted(self.sv, s, side="right") - 1)

    def cells(self, s_from: float, s_to: float, e_max: float, ep_max: float, u_max: float):
        """``(lo, hi)`` ((n, 5) each): the cells of the segments starting in ``[s_from, s_to)`` (m):
        each segment's span and, where the polyline turns at its ends, the fans there (``e_y`` on
        the outside, ``|tau| <= e_max tan|theta|``: a rectangle around the fan's triangle); the
        state box |e_y| <= ``e_max``, |e~_psi| <= ``ep_max``, |u~| <= ``u_max``."""
        i0, i1 = self.index(s_from), self.index(s_to)
        if self.sv[i0] < s_from:
            i0 += 1
        lo, hi = [], []
        for i in range(i0, i1 + (self.sv[i1] < s_to)):
            lo.append([-e_max, -ep_max, -u_max, 0.0, 3 * i])
            hi.append([e_max, ep_max, u_max, self.seg[i], 3 * i])
            for kind, theta in ((1, self.hs[i + 1] - self.hs[i]), (2, self.hs[i] - self.hs[i - 1])):
                tau = e_max * math.tan(abs(float(theta)))
                if tau > 0.0:
                    side = (-e_max, 0.0) if theta > 0 else (0.0, e_max)
                    r = (0.0, tau) if kind == 1 else (-tau, 0.0)
                    lo.append([side[0], -ep_max, -u_max, r[0], 3 * i + kind])
                    hi.append([side[1], ep_max, u_max, r[1], 3 * i + kind])
        return np.array(lo, dtype=float), np.array(hi, dtype=float)

    def pose(self, e_y, r, code) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World position ``(x, y)`` and the foot point's arc length s (m) of float cells' points."""
        i, kind = _cell(code)
        along = np.asarray(r) + (kind == 1) * self.seg[i]
        px = self.vx[i] + along * self.ux[i] - e_y * self.uy[i]
        py = self.vy[i] + along * self.uy[i] + e_y * self.ux[i]
        return px, py, self.sv[i] + np.where(kind == 0, r, (kind == 1) * self.seg[i])

    # ------------------------------------------------------------ the residual
    def residual(self, e_y, ep, u, r, code):
        """``[d_e_y, d_e_psi, dw]``: d = x~_{k+1} - (A x~ + B u~ + E w_k) (m, rad) for the state
        ``(e_y, e~_psi)`` (m, rad), the input u~ (rad) and the place ``(r, code)`` (see the module
        docstring), with the preview ``w_k = psi_k - psi_{k+1}`` anchored at the step; and dw
        (rad/s), how far re-anchoring at the new place moves the next step's entry
        (``w_{k+1}`` anchored at k+1 minus anchored at k): the residual against the entry a
        backup from this step's plan assumes is ``d - E dw`` one step later, so
        ``|d| + |E| max|dw|`` bounds both."""
        i, kind = _cell(code)
        pre = self._before(e_y, ep, u, r, i, kind)
        if not isinstance(e_y, Taylor2):
            c, mode = self._project(pre["qx"], pre["qy"], i)
            return self._after(pre, i, c, mode)
        return self._enclose_after(pre, i)

    def _before(self, e_y, ep, u, r, i, kind) -> dict:
        """The step up to the new pose, in segment i's frame: ``qx, qy`` (m), ``phi`` (rad, from
        h_i), the preview ``psi0, psi1`` (rad/s) and the state and input."""
        v, ts = self.v, self.ts
        seg = self.seg[i] * (kind == 1)
        s = (r * (kind == 0) + seg) + self.sv[i]
        H0, k0 = self.H(s), self.kappa(s)
        pos1 = s + (v * ts) / (1.0 - k0 * e_y)
        H1, k1 = self.H(pos1), self.kappa(pos1)
        pos2 = pos1 + (v * ts) / (1.0 - k1 * e_y)
        H2 = self.H(pos2)
        # the third entry as ``heading_rates``' two passes give it: the curvature at the second
        # position of the first pass, which took the nominal s + v ts for the first step's curvature
        pos2_first = pos1 + (v * ts) / (1.0 - self.kappa(s + v * ts) * e_y)
        pos3 = pos2 + (v * ts) / (1.0 - self.kappa(pos2_first) * e_y)
        psi0, psi1, psi2 = (H1 - H0) / ts, (H2 - H1) / ts, (self.H(pos3) - H2) / ts
        beta = u + self.U1 * psi0
        phi = (H0 - self.hs[i]) + (ep + self.X1 * psi0)
        qx, qy = r + seg, e_y
        step = v * self.dt
        turn = (v * self.dt / self.half_length) * iv.sin(beta)
        for _ in range(self.frames):
            a = phi + beta
            qx, qy = qx + step * iv.cos(a), qy + step * iv.sin(a)
            phi = phi + turn
        return {"qx": qx, "qy": qy, "phi": phi, "psi0": psi0, "psi1": psi1, "psi2": psi2, "e_y": e_y, "ep": ep, "u": u}

    def _frame(self, i: np.ndarray, c: np.ndarray):
        """Vertex c and segment c's direction in segment i's frame: ``(rx, ry, cos, sin)``."""
        dx, dy = self.vx[c] - self.vx[i], self.vy[c] - self.vy[i]
        ux, uy = self.ux[i], self.uy[i]
        rx, ry = dx * ux + dy * uy, -dx * uy + dy * ux
        cos, sin = self.ux[c] * ux + self.uy[c] * uy, -self.ux[c] * uy + self.uy[c] * ux
        return rx, ry, cos, sin

    def _project(self, qx: np.ndarray, qy: np.ndarray, i: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``Track.project``'s choice for float poses: the segment c (extended index) and its
        parameter's clamp (``mode``: 0 none, 1 at the end, -1 at the start)."""
        offs = np.arange(LOCAL[0], LOCAL[1] + 1)
        k = i[:, None] + offs[None, :]
        rx, ry, _, _ = self._frame(i[:, None], k)
        d2 = (qx[:, None] - rx) ** 2 + (qy[:, None] - ry) ** 2
        j = k[np.arange(k.shape[0]), np.argmin(d2, axis=1)]
        best = None
        for c in (j - 1, j):
            rx, ry, cs, sn = self._frame(i, c)
            t_raw = (qx - rx) * cs + (qy - ry) * sn
            t = np.clip(t_raw, 0.0, self.seg[c])
            fx, fy = rx + t * cs, ry + t * sn
            dist2 = (qx - fx) ** 2 + (qy - fy) ** 2
            mode = np.where(t_raw > self.seg[c], 1, np.where(t_raw < 0.0, -1, 0))
            if best is None:
                best = (dist2, c, mode)
            else:
                win = dist2 < best[0]
                best = (np.where(win, dist2, best[0]), np.where(win, c, best[1]), np.where(win, mode, best[2]))
        return best[1], best[2]

    def _after(self, pre: dict, i: np.ndarray, c: np.ndarray, mode: np.ndarray) -> list:
        """The residual with the new foot point on segment c, its parameter clamped at the end
        where ``mode`` is 1 and at the start where it is -1."""
        v, ts = self.v, self.ts
        rx, ry, cs, sn = self._frame(i, c)
        dx, dy = pre["qx"] - rx, pre["qy"] - ry
        lat = dy * cs - dx * sn
        mode = np.asarray(mode)
        free = (mode == 0).astype(float)
        s1 = (dx * cs + dy * sn) * free + ((mode == 1) * self.seg[c] + self.sv[c])
        H1, k1 = self.H(s1), self.kappa(s1)
        e_psi1 = pre["phi"] + (self.hs[i] - H1)
        pos = s1 + (v * ts) / (1.0 - k1 * lat)
        H2 = self.H(pos)
        psi_next = (H2 - H1) / ts
        pos2 = pos + (v * ts) / (1.0 - self.kappa(pos) * lat)
        w_next = psi_next - (self.H(pos2) - H2) / ts  # the next step's entry anchored there
        x1 = (lat, e_psi1 - self.X1 * psi_next)
        w = pre["psi0"] - pre["psi1"]
        x = (pre["e_y"], pre["ep"])
        out = []
        for row in range(2):
            pred = self.B[row, 0] * pre["u"] + self.E[row, 0] * w
            for col in range(2):
                pred = pred + self.A[row, col] * x[col]
            out.append(x1[row] - pred)
        out.append(w_next - (pre["psi1"] - pre["psi2"]))  # the re-anchoring's change of that entry
        return out

    # ------------------------------------------------------------ the new foot point over boxes
    def _candidates(self, qx: Taylor2, qy: Taylor2, i: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every (segment, clamp) ``project`` can choose for a pose in each box: ``(c, mode, ok)``
        ((m, n) each; ``mode`` as in ``_project``; ``ok`` marks the real candidates, first ones
        first). A box is unknown (``ok`` all False in its row) where a vertex outside the local
        range cannot be proven farther than one inside it.

        The pose's range is taken in the frame of the segment the box's centre projects to (the
        Taylor models rotated there, so the box around the thin set of new poses stays thin), and
        a segment is a candidate where: free, its parameter's range meets [0, seg], one of its
        vertices can be the nearest, and it can beat its partner in that vertex's pair (its
        distance's lower bound at most the partner's upper); clamped at its end, its end vertex can
        be the nearest and the next segment's parameter can be <= 0 (the fan there); clamped at
        its start, the fan at its start vertex (the float tie with the previous segment)."""
        b, _ = self._project(qx.c, qy.c, i)  # the reference frame's segment
        rx, ry, cs, sn = self._frame(i, b)
        dx, dy = qx - rx, qy - ry
        px, py = dx * cs + dy * sn, dy * cs - dx * sn
        x_lo, x_hi = px.bounds()
        y_lo, y_hi = py.bounds()
        xc, yc = 0.5 * (x_lo + x_hi), 0.5 * (y_lo + y_hi)
        wx, wy = (0.5 * (x_hi - x_lo))[:, None], (0.5 * (y_hi - y_lo))[:, None]
        xc, yc = xc[:, None], yc[:, None]

        def dist2(k):  # lower and upper bounds of |p - v_k|^2 over the boxes ((m, n) each)
            vx, vy, _, _ = self._frame(b[:, None], k)
            ax, ay = np.abs(xc - vx), np.abs(yc - vy)
            nx, ny = np.maximum(ax - wx, 0.0), np.maximum(ay - wy, 0.0)
            fx, fy = ax + wx, ay + wy
            return nx * nx + ny * ny, fx * fx + fy * fy

        offs = np.arange(LOCAL[0], LOCAL[1] + 1)
        k = i[:, None] + offs[None, :]
        d_lo, d_hi = dist2(k)
        reach = np.sqrt(d_hi.min(axis=1)) + _TOL  # the nearest vertex (and the chosen foot) lie within this
        far = np.r_[np.arange(-self.half - 1, LOCAL[0]), np.arange(LOCAL[1] + 1, self.half + 2)]
        f_lo, _ = dist2(i[:, None] + far[None, :])
        window_ok = np.sqrt(f_lo.min(axis=1)) > reach
        near = np.sqrt(d_lo) <= reach[:, None]  # vertices that can be the nearest one
        segs = k[:, :-1]  # segments from vertex offset LOCAL[0] to LOCAL[1] - 1
        vx, vy, cs, sn = self._frame(b[:, None], segs)
        tc = (xc - vx) * cs + (yc - vy) * sn
        tw = np.abs(cs) * wx + np.abs(sn) * wy + _TOL
        t_lo, t_hi = tc - tw, tc + tw
        lc = (yc - vy) * cs - (xc - vx) * sn
        lw = np.abs(sn) * wx + np.abs(cs) * wy + _TOL
        lat_lo, lat_hi = np.maximum(np.abs(lc) - lw, 0.0), np.abs(lc) + lw
        seg = self.seg[segs]
        over = np.maximum(np.maximum(-t_lo, t_hi - seg), 0.0)
        d_seg_hi = np.sqrt(lat_hi * lat_hi + over * over)  # the clamped distance's upper bound
        inf = np.full((t_lo.shape[0], 1), np.inf)
        prev_hi = np.concatenate([inf, d_seg_hi[:, :-1]], axis=1)
        next_hi = np.concatenate([d_seg_hi[:, 1:], inf], axis=1)
        sharp = self._sharpen(px, py, b, i, t_lo, t_hi, near)
        pair_lo = near[:, :-1] & (lat_lo <= prev_hi)  # j = c: the pair (c - 1, c)
        pair_hi = near[:, 1:] & (lat_lo <= next_hi)  # j = c + 1: the pair (c, c + 1)
        if sharp is not None:
            self._sharpen_pairs(sharp, t_lo, t_hi, seg, pair_lo, pair_hi)
        free = (pair_lo | pair_hi) & (t_hi >= 0.0) & (t_lo <= seg) & (lat_lo <= reach[:, None])
        # clamped at the end: j = c + 1 and segment c + 1's own parameter <= 0 (the last one's
        # successor is not tabulated: kept); at the start: the fan at v_c, as the end of c - 1
        next_lo = np.concatenate([t_lo[:, 1:], -inf], axis=1)
        end = near[:, 1:] & (t_hi >= seg) & (next_lo <= 0.0)
        prev_t = np.concatenate([inf, t_hi[:, :-1] - seg[:, :-1]], axis=1)
        start = near[:, :-1] & (t_lo <= 0.0) & (prev_t >= 0.0)
        c = np.concatenate([segs, segs, segs], axis=1)
        zeros = np.zeros(free.shape, np.int64)
        mode = np.concatenate([zeros, zeros + 1, zeros - 1], axis=1)
        ok = np.concatenate([free, end, start], axis=1) & window_ok[:, None]
        order = np.argsort(~ok, axis=1, kind="stable")  # real candidates first
        rows = np.arange(c.shape[0])[:, None]
        return c[rows, order], mode[rows, order], ok[rows, order]

    def _sharpen(self, px, py, b, i, t_lo, t_hi, near, reach: int = 3):
        """Sharpen, in place, the tests for the segments and vertices within ``reach`` of the
        reference b from the Taylor models of the pose (``px, py`` in b's frame) instead of its
        bounding box, where the pose's spread cancels: the segments' parameter ranges, and the
        vertices that cannot be the nearest (``|p - v_k|^2 - |p - v_l|^2``, linear in p, > 0 over
        the box for l one of b's vertices). Returns what ``_sharpen_pairs`` needs (None where the
        reference is too near the local range's end: the box tests stand)."""
        offs = np.arange(-reach, reach + 1)
        cols = (b - i - LOCAL[0])[:, None] + offs[None, :]
        if cols.min() < 1 or cols.max() >= t_lo.shape[1] - 1:
            return None
        r = np.arange(b.size)
        lats = []
        for n, o in enumerate(offs):
            vx, vy, cs, sn = self._frame(b, b + o)
            dx, dy = px - vx, py - vy
            lo, hi = (dx * cs + dy * sn).bounds()
            col = cols[:, n]
            t_lo[r, col] = np.maximum(t_lo[r, col], lo - _TOL)
            t_hi[r, col] = np.minimum(t_hi[r, col], hi + _TOL)
            lats.append(dy * cs - dx * sn)
        for o in np.r_[offs, reach + 1]:  # the vertices of those segments
            vx, vy, _, _ = self._frame(b, b + o)
            out = np.zeros(b.size, bool)
            for ref in (0, 1):
                wx, wy, _, _ = self._frame(b, b + ref)
                g = (px * (2.0 * (wx - vx)) + py * (2.0 * (wy - vy))) + ((vx * vx + vy * vy) - (wx * wx + wy * wy))
                out |= (g.bounds()[0] > _TOL) & (o != ref)
            col = (b - i - LOCAL[0]) + o
            near[r, col] &= ~out
        return cols, lats

    def _sharpen_pairs(self, sharp, t_lo, t_hi, seg, pair_lo, pair_hi) -> None:
        """In each pair of neighbouring segments free over the box whose distances keep one sign,
        the proven loser (``|lat_c| > |lat_partner|`` everywhere, from the Taylor model of their
        difference) is no candidate of that pair (the first of a pair wins ties)."""
        cols, lats = sharp
        r = np.arange(cols.shape[0])
        for n in range(cols.shape[1] - 1):  # the pair (c, c + 1) at columns n, n + 1
            c0, c1 = cols[:, n], cols[:, n + 1]
            free0 = (t_lo[r, c0] >= 0.0) & (t_hi[r, c0] <= seg[r, c0])
            free1 = (t_lo[r, c1] >= 0.0) & (t_hi[r, c1] <= seg[r, c1])
            a_lo, a_hi = lats[n].bounds()
            b_lo, b_hi = lats[n + 1].bounds()
            sign = np.where((a_lo > 0) & (b_lo > 0), 1.0, np.where((a_hi < 0) & (b_hi < 0), -1.0, 0.0))
            d_lo, d_hi = (lats[n] - lats[n + 1]).bounds()
            gap_lo = np.where(sign > 0, d_lo, -d_hi)  # |lat_c| - |lat_{c+1}| over the box
            gap_hi = np.where(sign > 0, d_hi, -d_lo)
            same = sign != 0.0
            pair_hi[r, c0] &= ~(same & free1 & (gap_lo > _TOL))  # c loses: strictly farther
            pair_lo[r, c1] &= ~(same & free0 & (gap_hi < -_TOL))  # c + 1 loses: not strictly nearer

    def _enclose_after(self, pre: dict, i: np.ndarray) -> list:
        """The residual's Taylor models over boxes: the mean M of the candidates' polynomials, with
        the remainder ``max_k |F_k - M|`` (each candidate's model F_k with its own remainder), so
        it holds whichever candidate ``project`` chooses (see the module docstring)."""
        c, mode, ok = self._candidates(pre["qx"], pre["qy"], i)
        m = i.size
        n = ok.sum(axis=1)
        known = n > 0
        per_rank = []
        for rank in range(ok.shape[1]):
            rows = np.nonzero(ok[:, rank])[0] if rank else np.arange(m)
            if rows.size == 0:
                break
            sub = pre if rank == 0 else {k: _take(x, rows) for k, x in pre.items()}
            cc = np.where(ok[rows, rank], c[rows, rank], i[rows]) if rank == 0 else c[rows, rank]
            per_rank.append((rows, self._after(sub, i[rows], cc, mode[rows, rank])))
        res = []
        weight = 1.0 / np.maximum(n, 1)
        for j in range(3):
            mean = None
            for rows, out in per_rank:
                part = _embed(out[j].exact(), rows, m) * weight
                mean = part if mean is None else mean + part
            mean = mean.exact()
            extra = np.zeros(m)
            for rows, out in per_rank:
                lo, hi = (out[j] - _take(mean, rows)).bounds()
                extra[rows] = np.maximum(extra[rows], np.maximum(np.abs(lo), np.abs(hi)))
            res.append(mean._set_e(np.where(known, extra, np.inf)))
        return res


def _embed(x: Taylor2, rows: np.ndarray, m: int) -> Taylor2:
    """A Taylor model over ``m`` boxes holding ``x`` at ``rows`` and 0 elsewhere."""
    if rows.size == m:
        return x
    c, e = np.zeros(m), np.zeros(m)
    L, Q = np.zeros((x.L.shape[0], m)), np.zeros((x.L.shape[0], x.L.shape[0], m))
    c[rows], e[rows], L[:, rows], Q[:, :, rows] = x.c, x.e, x.L, x.Q
    return Taylor2(c, L, Q, e)
