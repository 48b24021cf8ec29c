"""The centreline of a closed highway-env track (``racetrack-v0``) as a smooth polyline.

highway-env builds the track from straight and circular lanes, two side by side per section; lane
1 lies at lateral +w (one lane width) of lane 0 in every section. The road's centre is lane 0 at
lateral +w/2. Consecutive sections do not quite meet (gaps of up to 0.35 m and kinks of ~1 deg
between lane ends), so following highway-env's own lanes would make e_y and e_psi jump at every
section change. ``Track`` samples the centre every ``ds`` metres around the loop, smooths it with
a Gaussian kernel (standard deviation ``smooth`` metres) into one continuous curve, and keeps its arc
length s, heading (unwrapped) and curvature kappa = d heading / d s. ``deviation`` is the largest
distance between the smoothed curve and the true centre (the shield's road bound subtracts it).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Track"]


class Track:
    """Closed centreline of a two-lane highway-env track (see the module docstring).

    ``s`` (K,) arc length (m), ``x``, ``y`` (K,) positions, ``heading`` (K,) unwrapped (rad),
    ``kappa`` (K,) curvature (1/m), ``length`` of one lap (m), ``turn`` the heading change over one
    lap (rad, ±2 pi), ``lane_width`` (m), ``deviation`` (m, see the module docstring).
    """

    def __init__(self, network, start: tuple[str, str] = ("a", "b"), ds: float = 0.1, smooth: float = 3.0) -> None:
        pts, raw = [], []
        frm, to = start
        width = None
        for _ in range(len(network.graph) + 1):
            lane = network.get_lane((frm, to, 0))
            width = float(lane.width_at(0.0)) if width is None else width
            ss = np.arange(0.0, float(lane.length), ds)
            pts.extend(lane.position(float(si), width / 2) for si in ss)
            frm, to = to, next(iter(network.graph[to]))
            if (frm, to) == start:
                break
        else:
            raise ValueError("the road network is not a closed loop from its first section")
        raw = np.array(pts, dtype=float)
        k = max(1, round(3 * smooth / ds))  # a Gaussian kernel of standard deviation ``smooth``, cut at 3 sigma
        u = np.arange(-k, k + 1) * ds / smooth
        kernel = np.exp(-0.5 * u * u)
        kernel /= kernel.sum()
        padded = np.vstack([raw[-k:], raw, raw[:k]])
        P = np.column_stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)])
        d = np.diff(np.vstack([P, P[:1]]), axis=0)
        seg = np.hypot(d[:, 0], d[:, 1])
        self.x, self.y = P[:, 0].copy(), P[:, 1].copy()
        self.s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
        self.length = float(seg.sum())
        # each segment's direction is the heading at its midpoint; in between it is interpolated
        self.heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        self.turn = float(np.round((self.heading[-1] - self.heading[0]) / (2 * math.pi)) * 2 * math.pi)
        self._s_mid = self.s + 0.5 * seg
        kappa = np.gradient(self.heading, self._s_mid)
        self.kappa = np.convolve(np.concatenate([kappa[-k:], kappa, kappa[:k]]), kernel, mode="valid")
        self.lane_width = float(width)
        self._seg = seg
        self._dir = d / seg[:, None]
        # the smoothed curve against the true centre (sampled points of the raw centre)
        sub = raw[:: max(1, k // 5)]
        self.deviation = float(max(self._distance(p) for p in sub))
        self.kappa_max = float(np.max(np.abs(self.kappa)))
        # the polyline's own curvature: the heading's turn at each vertex over the mean of the two
        # segments there; a point off the centre line is projected with it (``projection_jump``)
        dh = np.abs(np.diff(np.concatenate([self.heading, [self.heading[0] + self.turn]])))
        disc = dh / (0.5 * (seg + np.roll(seg, -1)))
        self.turn_max = float(dh.max())
        self._kabs_base = np.maximum(np.abs(self.kappa), np.roll(disc, 1))  # per segment: its start vertex
        self._kabs_base = np.maximum(self._kabs_base, disc)  # and its end vertex
        self.kappa_bound = float(self._kabs_base.max())
        self._kabs_radius, self._kabs = None, None
        gaps = self._find_holes(network, start)
        self.holes = gaps + self._find_junction_holes(network, start, gaps)
        self.dkappa_max = float(np.max(np.abs(np.gradient(self.kappa, self.s))))

    def _find_holes(self, network, start: tuple[str, str], ds: float = 0.5) -> list[tuple[float, float, float, float]]:
        """Strips inside the road that highway-env counts as off-road: where a section's two lanes lie
        more than a lane width apart, the gap between their edges belongs to neither (highway-env's
        ``on_road`` asks whether the CoG lies on its closest lane). Returns ``(s_from, s_to, e_lo,
        e_hi)`` boxes in this track's coordinates (m), padded by ``ds`` along and 0.01 m across."""
        w = self.lane_width
        rows = []
        frm, to = start
        for _ in range(len(network.graph) + 1):
            lanes = network.graph[frm][to]
            if len(lanes) >= 2:
                l0, l1 = lanes[0], lanes[1]
                for si in np.arange(0.0, float(l0.length), ds):
                    centre1 = l1.local_coordinates(l0.position(float(si), 0.0))
                    gap = abs(float(centre1[1])) - w  # > 0: the lanes' edges do not touch
                    if gap > 1e-9:
                        a = self.project(l0.position(float(si), w / 2))
                        b = self.project(l0.position(float(si), w / 2 + gap))
                        rows.append((a[0], min(a[1], b[1]), max(a[1], b[1])))
            frm, to = to, next(iter(network.graph[to]))
            if (frm, to) == start:
                break
        holes: list[list[float]] = []
        for s_row, lo, hi in sorted(rows):
            if holes and s_row - holes[-1][1] <= 1.5 * ds:
                h = holes[-1]
                h[1], h[2], h[3] = s_row, min(h[2], lo), max(h[3], hi)
            else:
                holes.append([s_row, s_row, lo, hi])
        return [(h[0] - ds, h[1] + ds, h[2] - 0.01, h[3] + 0.01) for h in holes]

    def _find_junction_holes(
        self,
        network,
        start: tuple[str, str],
        gaps: list[tuple[float, float, float, float]],
        reach: float = 1.5,
        ds: float = 0.1,
        de: float = 0.02,
        tilt: float = 0.5,
    ) -> list[tuple[float, float, float, float]]:
        """Slivers at the lanes' common edge next to a junction of two sections that highway-env
        counts as off-road: its closest lane adds the distance past a lane's end to the lateral one,
        so just before a section starts a point 0.01 m inside lane 0 can be nearest to lane 1 and
        off it. Found on a grid (``reach`` m along either side of each junction every ``ds``,
        ±0.2 m across every ``de``, the road's heading and ±``tilt`` rad) with highway-env's own
        lane test; each junction's points outside the ``gaps`` (``_find_holes``) as one box padded
        by a grid step."""
        out = []
        frm, to = start
        for _ in range(len(network.graph) + 1):
            lane0 = network.graph[frm][to][0]
            s0 = self.project(lane0.position(0.0, self.lane_width / 2))[0]
            found = []
            for si in s0 + np.arange(-reach, reach + 1e-9, ds):
                i = int(np.searchsorted(self.s, si % self.length)) % self.x.size
                h = float(self.heading[i])
                for e in np.arange(-0.2, 0.2 + 1e-9, de):
                    p = np.array([self.x[i] - e * math.sin(h), self.y[i] + e * math.cos(h)])
                    if any(a <= float(self.s[i]) <= b and lo <= e <= hi for a, b, lo, hi in gaps):
                        continue
                    for dh in (-tilt, 0.0, tilt):
                        if not network.get_lane(network.get_closest_lane_index(p, h + dh)).on_lane(p):
                            found.append((float(self.s[i]), float(e)))
                            break
            if found:
                ss, es = np.array(found).T
                off = (ss - s0 + self.length / 2) % self.length - self.length / 2  # along, across the seam
                if np.max(np.abs(es)) > 0.2 - de / 2 or np.max(np.abs(off)) > reach - ds / 2:
                    raise RuntimeError(f"a junction sliver near s = {s0:.1f} m reaches the edge of its scan")
                s_lo, s_hi = float(ss.min()), float(ss.max())
                if s_hi - s_lo > self.length / 2:  # the junction at the seam: unwrap
                    ss = np.where(ss > self.length / 2, ss - self.length, ss)
                    s_lo, s_hi = float(ss.min()), float(ss.max())
                out.append((s_lo - ds, s_hi + ds, float(es.min()) - de, float(es.max()) + de))
            frm, to = to, next(iter(network.graph[to]))
            if (frm, to) == start:
                break
        return out

    def _distance(self, p: np.ndarray) -> float:
        return abs(self.project(p)[1])

    # ------------------------------------------------------------------ queries
    def project(self, p: np.ndarray, s_guess: float | None = None, window: float = 25.0) -> tuple[float, float, float]:
        """Foot point of position ``p`` (2,): ``(s, e_y, heading)``; e_y > 0 towards lane 1 (the
        lanes' lateral direction). ``s_guess`` limits the search to ``window`` metres around it."""
        px, py = float(p[0]), float(p[1])
        K = self.x.shape[0]
        if s_guess is None:
            idx = np.arange(K)
        else:
            i0 = int(np.searchsorted(self.s, s_guess % self.length))
            half = int(window / (self.length / K))
            idx = (i0 + np.arange(-half, half + 1)) % K
        dx, dy = px - self.x[idx], py - self.y[idx]
        j = int(idx[np.argmin(dx * dx + dy * dy)])
        best = None
        for i in ((j - 1) % K, j):  # the foot point lies on one of the two segments at the nearest vertex
            ux, uy = self._dir[i]
            t = min(max((px - self.x[i]) * ux + (py - self.y[i]) * uy, 0.0), float(self._seg[i]))
            fx, fy = self.x[i] + t * ux, self.y[i] + t * uy
            dist2 = (px - fx) ** 2 + (py - fy) ** 2
            if best is None or dist2 < best[0]:
                lat = -(px - fx) * uy + (py - fy) * ux
                best = (dist2, (float(self.s[i]) + t) % self.length, lat)
        return best[1], best[2], float(self.heading_at(best[1]))

    def projection_jump(self, lateral: float) -> float:
        """How far (m) ``project``'s s can run ahead of or lag behind a smooth arc length for a point
        within ``lateral`` (m) of the centre line: on the inside of a vertex turning by theta the
        foot point jumps by ``2 lateral tan(theta / 2)`` (from one segment to the next); on the
        outside it rests on the vertex for as long. Between jumps s moves at the rate of the
        polyline's curvature ``kappa_bound``: so a difference of two projections is within the
        smooth one ± this."""
        return 2.0 * float(lateral) * math.tan(self.turn_max / 2.0)

    def heading_rates(self, s: np.ndarray, e: np.ndarray, v: float, ts: float, n_steps: int) -> np.ndarray:
        """The road's heading rate psi_dot_des (rad/s) over the next ``n_steps`` steps of ``ts`` s
        from each anchor ``(s_i, e_i)`` (arc length and offset, m; (K,) each) at speed ``v`` (m/s):
        the heading change over each step's progress ``v ts / (1 - kappa e)`` at the anchor's
        offset, the curvature where the step starts (two passes: nominal positions, then the
        positions they give). ``(K, n_steps)``."""
        s = np.asarray(s, dtype=float).reshape(-1, 1)
        e = np.asarray(e, dtype=float).reshape(-1, 1)
        pos = s + v * ts * np.arange(n_steps + 1)
        zero = np.zeros((s.shape[0], 1))
        for _ in range(2):
            step = v * ts / (1.0 - self.curvature(pos[:, :-1]) * e)
            pos = s + np.concatenate([zero, np.cumsum(step, axis=1)], axis=1)
        return np.diff(self.heading_at(pos), axis=1) / ts

    def heading_at(self, s: np.ndarray | float) -> np.ndarray | float:
        """Unwrapped heading (rad) at arc length ``s`` (m), continued over laps (any real s)."""
        s = np.asarray(s, dtype=float)
        laps = np.floor(s / self.length)
        r = s - laps * self.length  # in [0, length): interpolate between segment midpoints, across the seam
        sm = np.concatenate([[self._s_mid[-1] - self.length], self._s_mid, [self._s_mid[0] + self.length]])
        hm = np.concatenate([[self.heading[-1] - self.turn], self.heading, [self.heading[0] + self.turn]])
        return np.interp(r, sm, hm) + laps * self.turn

    def curvature(self, s: np.ndarray | float) -> np.ndarray | float:
        """Curvature (1/m) at arc length ``s`` (m), periodic."""
        return np.interp(np.mod(s, self.length), self._s_mid, self.kappa, period=self.length)

    def max_abs_curvature_near(self, s: np.ndarray, radius: float) -> np.ndarray:
        """The largest curvature (1/m; |kappa| and the polyline's own, ``kappa_bound``) within
        ``radius`` metres of each arc length ``s`` (m), periodic (a sliding maximum over the
        segments, tabulated once per radius)."""
        if self._kabs_radius != radius:
            from scipy.ndimage import maximum_filter1d

            width = 2 * math.ceil(radius / float(self._seg.min())) + 1
            self._kabs = maximum_filter1d(self._kabs_base, size=width, mode="wrap")
            self._kabs_radius = radius
        return np.interp(np.mod(s, self.length), self._s_mid, self._kabs, period=self.length)
