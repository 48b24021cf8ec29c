"""Top-down rendering of the lane-keeping road into a numpy RGB image (no display needed)."""

from __future__ import annotations

import numpy as np

from ..constraints import LaneConstraints

__all__ = ["LaneRenderer"]

GRASS = (70, 140, 70)
ROAD = (95, 95, 95)
EDGE = (245, 245, 245)
CENTRE = (230, 200, 40)
OBSTACLE = (200, 40, 40)
CAR = (40, 90, 220)
PATH = (20, 30, 120)


class LaneRenderer:
    """Draws a window from 15 m behind to 65 m ahead of the car; 6 px/m along, 8 px/m across."""

    def __init__(self, constraints: LaneConstraints, car_length: float, behind: float = 15.0, ahead: float = 65.0):
        self.c, self.car_length = constraints, car_length
        self.behind, self.ahead = behind, ahead
        self.px_x, self.px_y = 6.0, 8.0
        self.y_span = constraints.road_half_width + 2.0
        self.W = round((behind + ahead) * self.px_x)
        self.H = round(2 * self.y_span * self.px_y)
        self._fig = None

    def _col(self, s: np.ndarray | float, s_car: float) -> np.ndarray:
        return np.round((np.asarray(s) - (s_car - self.behind)) * self.px_x).astype(int)

    def _row(self, y: np.ndarray | float) -> np.ndarray:
        return np.round((self.y_span - np.asarray(y)) * self.px_y).astype(int)

    def _rect(self, img, s0, s1, y0, y1, s_car, color) -> None:
        c0, c1 = np.clip(self._col([s0, s1], s_car), 0, self.W)
        r0, r1 = np.clip(self._row([y1, y0]), 0, self.H)
        if c1 > c0 and r1 > r0:
            img[r0:r1, c0:c1] = color

    def draw(self, s_car: float, e_y: float, obstacles, path) -> np.ndarray:
        """RGB image ``(H, W, 3)`` uint8 of the road around the car at ``(s_car, e_y)``."""
        img = np.empty((self.H, self.W, 3), dtype=np.uint8)
        img[:] = GRASS
        half = self.c.road_half_width
        lo, hi = s_car - self.behind, s_car + self.ahead
        self._rect(img, lo, hi, -half, half, s_car, ROAD)
        for y in (-half, half):
            r = int(self._row(y))
            img[max(r - 1, 0) : r + 1, :] = EDGE
        dash0 = np.floor(lo / 6.0) * 6.0
        for s in np.arange(dash0, hi, 6.0):
            self._rect(img, s, s + 3.0, -0.08, 0.08, s_car, CENTRE)
        for o in obstacles:
            if o.s + o.length >= lo and o.s <= hi:
                self._rect(img, o.s, o.s + o.length, o.y_min, o.y_max, s_car, OBSTACLE)
        if len(path) > 1:
            p = np.asarray(path)
            cols, rows = self._col(p[:, 0], s_car), self._row(p[:, 1])
            ok = (cols >= 0) & (cols < self.W) & (rows >= 0) & (rows < self.H)
            img[rows[ok], cols[ok]] = PATH
        w = self.c.vehicle_width
        self._rect(img, s_car - self.car_length / 2, s_car + self.car_length / 2, e_y - w / 2, e_y + w / 2, s_car, CAR)
        return img

    def show(self, frame: np.ndarray) -> None:
        """Display a frame in a matplotlib window (render_mode="human")."""
        from ..extras import require

        require("matplotlib", 'render_mode="human"')
        import matplotlib.pyplot as plt

        if self._fig is None:
            plt.ion()
            self._fig, ax = plt.subplots(figsize=(self.W / 80, self.H / 80))
            ax.set_axis_off()
            self._im = ax.imshow(frame)
        else:
            self._im.set_data(frame)
        self._fig.canvas.draw_idle()
        plt.pause(0.001)

    def close(self) -> None:
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None
