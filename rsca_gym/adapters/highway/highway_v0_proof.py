"""The disturbance box of ``highway-v0``'s ego on its straight road, proven (``HighwayEnvAdapter``).

**The step.** highway-env moves its kinematic ``Vehicle`` by F explicit Euler frames of dt per
action (``Vehicle.step``): the position by ``v [cos(psi + beta), sin(psi + beta)] dt`` with the
heading before the frame's turn, then the heading by ``v sin(beta) / (L/2) dt``, then the speed by
``a dt``; beta and a are held over the F frames. On a straight lane along x the shield's state
``x = [e_y, e_psi]`` is the lateral offset and the heading itself, so the step is exactly

    e_y+   = e_y + sum_j v_j dt sin(e_psi_j + beta),    e_psi_j+1 = e_psi_j + v_j sin(beta) dt / (L/2),
    v_j    = v_0 + j a dt    (j = 0 .. F-1).

**The model** is these frames linearised at ``e_psi = beta = 0`` and ``v = v_c`` (the speed
band's centre) and composed over the F frames (``linear_model``). **The residual**
``r = x+ - (A x + B beta)`` (``residual``) does not depend on e_y (its coefficient is 1 in both),
so its bound over the shield's whole domain is a bound over the box

    e_psi in [-h, h],  beta in [-b, b],  v_0 in [v_c - dv, v_c + dv],  a in [-a_max, a_max],

with ``a_max = min(2 dv / (F dt), |acceleration range|)``: every acceleration that keeps the speed
of the step's last frame in the band from a start in it (a superset: sound). ``proven_disturbance``
bounds ``max |r_i|`` over it by branch and bound on interval enclosures with outward rounding
(``bound.prove_max_abs``: a theorem, not a sample) to within 2 % of the largest value attained,
in well under a second, and adds ``FLOAT_ALLOWANCE`` for highway-env's own float rounding
(|y| <= 100 m, at most 60 frames: below 1e-13 m and rad) and the adapter's reading of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ... import interval as iv
from ...bound import box_vertices, prove_max_abs

__all__ = ["FLOAT_ALLOWANCE", "StraightRoadPhysics", "proven_disturbance"]

FLOAT_ALLOWANCE = 1e-11  # m, rad: highway-env's float rounding (below 1e-13 here) with a wide margin
REL_TOL = 0.02  # the proof stops when its bound is within 2 % of the largest value attained
_PROOFS: dict[StraightRoadPhysics, tuple[np.ndarray, np.ndarray, int]] = {}


@dataclass(frozen=True)
class StraightRoadPhysics:
    """Everything the residual depends on: the band's centre ``v_c`` and half-width ``dv`` (m/s),
    frames per action F, frame ``dt`` (s), the car's length ``L`` (m), the caps ``h`` on |e_psi| and
    ``b`` on |beta| (rad), and ``a_env`` the env's largest |acceleration| (m/s²)."""

    v_c: float
    dv: float
    frames: int
    dt: float
    L: float
    h: float
    b: float
    a_env: float

    def linear_model(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A (2, 2), B (2, 1))``: the F frames linearised at e_psi = beta = 0, v = v_c, composed."""
        v, dt = self.v_c, self.dt
        A1 = np.array([[1.0, v * dt], [0.0, 1.0]])
        B1 = np.array([[v * dt], [2.0 * v * dt / self.L]])
        A, B = np.eye(2), np.zeros((2, 1))
        for _ in range(self.frames):
            A, B = A1 @ A, A1 @ B + B1
        return A, B

    def a_max(self) -> float:
        """The largest |a| (m/s²) that keeps the speed in the band over one step (see the module docstring)."""
        return min(2.0 * self.dv / (self.frames * self.dt), self.a_env)

    def domain(self) -> tuple[np.ndarray, np.ndarray]:
        """The box ``(lo, hi)`` over ``(e_psi, beta, v_0, a)``."""
        a = self.a_max()
        return (
            np.array([-self.h, -self.b, self.v_c - self.dv, -a]),
            np.array([self.h, self.b, self.v_c + self.dv, a]),
        )

    def residual(self, e_psi, beta, v0, a) -> list:
        """``[r_e_y, r_e_psi]`` of one step (floats, numpy arrays or ``Interval``s; see the module docstring)."""
        A, B = self.linear_model()
        y, h, v = e_psi * 0.0, e_psi, v0
        turn = self.dt / (self.L / 2.0)
        for _ in range(self.frames):
            y = y + v * self.dt * iv.sin(h + beta)
            h = h + v * iv.sin(beta) * turn
            v = v + a * self.dt
        return [y - (A[0, 1] * e_psi + B[0, 0] * beta), h - (A[1, 1] * e_psi + B[1, 0] * beta)]


def proven_disturbance(phys: StraightRoadPhysics) -> tuple[np.ndarray, np.ndarray, int]:
    """``(D (2,), attained (2,), boxes)``: the proven half-widths of the residual's box (plus
    ``FLOAT_ALLOWANCE``), the largest |r_i| attained at a point of the domain, and the boxes the
    proof took. Memoised per ``phys``; raises ``RuntimeError`` if the proof does not converge."""
    if phys not in _PROOFS:
        for name in ("v_c", "dt", "L"):
            if not (math.isfinite(getattr(phys, name)) and getattr(phys, name) > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {getattr(phys, name)!r}")
        lo, hi = phys.domain()
        r = prove_max_abs(phys.residual, lo, hi, rel_tol=REL_TOL, seed_points=box_vertices(lo, hi))
        if not r.converged:
            raise RuntimeError(f"the residual's bound did not converge for {phys} ({r.boxes} boxes)")
        _PROOFS[phys] = (r.upper + FLOAT_ALLOWANCE, r.lower.copy(), int(r.boxes))
    D, attained, boxes = _PROOFS[phys]
    return D.copy(), attained.copy(), boxes
