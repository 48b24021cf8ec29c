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
so its bound over the shield's whole domain is a bound over the steps the shield can take:

    e_psi in [-h, h],  beta in [beta_lo(e_psi), beta_hi(e_psi)],
    v_0 in [v_c - dv, v_c + dv],  a in [a_lo(v_0), a_hi(v_0)].

**Only the steps the shield takes.** The domain is not the box X x U x band but two slices of it:

- ``[beta_lo, beta_hi]``: the slips within the cap ``b`` whose *nominal* next heading
  ``A11 e_psi + B1 beta`` lies within the heading cap h, ``beta_lo = max(-b, (-h - A11 e_psi) / B1)``
  and ``beta_hi = min(b, (h - A11 e_psi) / B1)``. Every input the RSCA applies has its nominal next
  state in ``X ⊖ D`` ⊆ X, whatever the residual: the agent's input because the Supervisor
  certifies only an x̂_{k+1} in ``X_{k+1} ⊖ D``; a plan's input (Controller, backup, the Theorem's
  candidate, a terminal law) ``ū + K (x - x̄)`` with ``x - x̄`` in Z because its nominal next is
  ``x̄+ + A_K (x - x̄)``, in ``(X ⊖ Z) ⊕ A_K Z`` ⊆ ``X ⊖ D`` (``A_K Z ⊕ D ⊆ Z``). The residual's
  bound over this slice therefore bounds every step by induction (a step in the slice has its
  residual in D, so the next state is in its tube and the next step is in the slice). The cut is
  what matters: the box's corner with the heading at its cap and the slip turning it further,
  which no certified step can take, set D in e_y (by 1.7-5.6 x at 15-1 Hz).
- ``[a_lo(v_0), a_hi(v_0)]``: the accelerations that keep the speed of the step's last frame in the
  band from a start v_0 in it (the frames' speeds are monotone in j, so then every frame's is) and
  within the env's range, ``a_lo = max(-a_env, (v_c - dv - v_0) / (F dt))`` and
  ``a_hi = min(a_env, (v_c + dv - v_0) / (F dt))`` (the band widened by ``SPEED_PAD`` for the
  rounding of the env's speed sums: a superset, sound). That is what the band's clip
  (``HighwayEnvAdapter.finalize_action``) can produce, not the box ``|a| <= 2 dv / (F dt)``
  around it: a start at the band's bottom with full braking never happens.

Both bounds are a max and a min of affine functions, so the domain is cut into at most 3 x 3 cells
where they are affine, and ``beta = beta_lo + s (beta_hi - beta_lo)``, ``a = a_lo + t (a_hi - a_lo)``
with s, t in [0, 1] map each cell's box onto it (``cells``; a formula chosen on the wrong side of a
rounded cut only widens the range: sound). ``proven_disturbance`` bounds ``max |r_i|`` over it by
branch and bound on interval enclosures with outward rounding (``bound.prove_max_abs``: a
theorem, not a sample) to within 2 % of the largest value attained, and adds ``FLOAT_ALLOWANCE``
for highway-env's own float rounding (|y| <= 100 m, at most 60 frames: below 1e-13 m and rad) and
the adapter's reading of it.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from ... import interval as iv
from ...bound import box_vertices, prove_max_abs

__all__ = ["FLOAT_ALLOWANCE", "SPEED_PAD", "StraightRoadPhysics", "proven_disturbance"]

FLOAT_ALLOWANCE = 1e-11  # m, rad: highway-env's float rounding (below 1e-13 here) with a wide margin
SPEED_PAD = 1e-9  # m/s: the band widened by this in the proof's domain (the env's speed sums round by ~1e-14)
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

    def _accel_affine(self) -> tuple[tuple, tuple]:
        """The acceleration's bounds as ``((L, (p0, p1)), (U, (q0, q1)))``: ``a_lo(v_0) = max(L, p0 + p1
        v_0)``, ``a_hi(v_0) = min(U, q0 + q1 v_0)`` (module docstring; ``_affine_cells``' arguments)."""
        T = self.frames * self.dt
        bottom, top = self.v_c - self.dv - SPEED_PAD, self.v_c + self.dv + SPEED_PAD
        return (-self.a_env, (bottom / T, -1.0 / T)), (self.a_env, (top / T, -1.0 / T))

    def _slip_affine(self) -> tuple[tuple, tuple]:
        """The slip's bounds in the same form, over e_psi: within the cap b, the nominal next heading
        ``A11 e_psi + B1 beta`` within the heading cap h."""
        A, B = self.linear_model()
        a11, b1 = float(A[1, 1]), float(B[1, 0])
        return (-self.b, (-self.h / b1, -a11 / b1)), (self.b, (self.h / b1, -a11 / b1))

    def accel_bounds(self, v0):
        """``(a_lo, a_hi)`` (m/s², floats or arrays like ``v0``): the accelerations that keep the
        step's speeds in the band (widened by ``SPEED_PAD``) from ``v0`` (m/s), within ``a_env``."""
        return _evaluate(self._accel_affine(), v0)

    def slip_bounds(self, e_psi):
        """``(beta_lo, beta_hi)`` (rad, like ``e_psi``): the slips within the cap whose nominal next
        heading ``A11 e_psi + B1 beta`` stays within the heading cap h (module docstring)."""
        return _evaluate(self._slip_affine(), e_psi)

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """The bounding box ``(lo (4,), hi (4,))`` over (e_psi, beta, v_0, a) of the domain (a superset)."""
        a_lo, _ = self.accel_bounds(self.v_c + self.dv)
        _, a_hi = self.accel_bounds(self.v_c - self.dv)
        return (
            np.array([-self.h, -self.b, self.v_c - self.dv, a_lo]),
            np.array([self.h, self.b, self.v_c + self.dv, a_hi]),
        )

    def cells(self) -> tuple[np.ndarray, np.ndarray]:
        """The proof's domain, ``(lo (k, 12), hi (k, 12))``: at most 9 cells over
        ``(e_psi, s, v_0, t, p0, p1, q0, q1, l0, l1, u0, u1)`` with
        ``beta = p0 + p1 e_psi + s (q0 + q1 e_psi - p0 - p1 e_psi)`` and
        ``a = l0 + l1 v_0 + t (u0 + u1 v_0 - l0 - l1 v_0)``, s and t in [0, 1]; p0..u1 are points in each
        cell (the bounds of beta and a are affine there; module docstring)."""
        heading = _affine_cells(-self.h, self.h, *self._slip_affine())
        speed = _affine_cells(self.v_c - self.dv, self.v_c + self.dv, *self._accel_affine())
        lo, hi = [], []
        for (e0, e1, p, q), (v0, v1, l, u) in ((h, v) for h in heading for v in speed):
            lo.append([e0, 0.0, v0, 0.0, *p, *q, *l, *u])
            hi.append([e1, 1.0, v1, 1.0, *p, *q, *l, *u])
        return np.array(lo), np.array(hi)

    @staticmethod
    def _between(x, t, l0, l1, u0, u1):
        """``lo(x) + t (hi(x) - lo(x))`` for affine ``lo = l0 + l1 x`` and ``hi = u0 + u1 x``."""
        lo = l0 + l1 * x
        return lo + t * ((u0 + u1 * x) - lo)

    def point(self, z: np.ndarray) -> np.ndarray:
        """Cell coordinates ``z`` ((m, 12), see ``cells``) as points ``(m, 4)`` over (e_psi, beta, v_0, a)."""
        z = np.atleast_2d(z)
        beta = self._between(z[:, 0], z[:, 1], *z[:, 4:8].T)
        return np.column_stack([z[:, 0], beta, z[:, 2], self._between(z[:, 2], z[:, 3], *z[:, 8:12].T)])

    def corners(self) -> np.ndarray:
        """The corners ``(m, 12)`` of every cell, in cell coordinates (``cells``), each once."""
        lo, hi = self.cells()
        return np.unique(np.vstack([box_vertices(a, b) for a, b in zip(lo, hi, strict=True)]), axis=0)

    def vertices(self) -> np.ndarray:
        """The corners ``(m, 4)`` over (e_psi, beta, v_0, a) of every cell (where maxima often lie)."""
        return self.point(self.corners())

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, 4)`` points over (e_psi, beta, v_0, a) drawn from the domain."""
        e_psi = rng.uniform(-self.h, self.h, n)
        v0 = rng.uniform(self.v_c - self.dv, self.v_c + self.dv, n)
        (b_lo, b_hi), (a_lo, a_hi) = self.slip_bounds(e_psi), self.accel_bounds(v0)
        return np.column_stack([e_psi, rng.uniform(b_lo, b_hi), v0, rng.uniform(a_lo, a_hi)])

    def contains(self, e_psi: float, beta: float, v0: float, a: float) -> bool:
        """Whether a step's (e_psi, beta, v_0, a) lies in the domain (the band not widened)."""
        (b_lo, b_hi), (a_lo, a_hi) = self.slip_bounds(e_psi), self.accel_bounds(v0)
        return bool(
            abs(e_psi) <= self.h and b_lo <= beta <= b_hi and abs(v0 - self.v_c) <= self.dv and a_lo <= a <= a_hi
        )

    def _cell_residual(self, e_psi, s, v0, t, p0, p1, q0, q1, l0, l1, u0, u1) -> list:
        beta = self._between(e_psi, s, p0, p1, q0, q1)
        return self.residual(e_psi, beta, v0, self._between(v0, t, l0, l1, u0, u1))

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


def _evaluate(bounds: tuple[tuple, tuple], x):
    """``(max(L, p0 + p1 x), min(U, q0 + q1 x))`` for ``bounds = ((L, (p0, p1)), (U, (q0, q1)))``."""
    (L, (p0, p1)), (U, (q0, q1)) = bounds
    return np.maximum(L, p0 + p1 * x), np.minimum(U, q0 + q1 * x)


def _affine_cells(x_lo: float, x_hi: float, lower: tuple, upper: tuple) -> list[tuple]:
    """Cells ``(x0, x1, (l0, l1), (u0, u1))`` covering ``[x_lo, x_hi]`` in which the bounds
    ``lo(x) = max(L, p0 + p1 x)`` and ``hi(x) = min(U, q0 + q1 x)`` (``lower = (L, (p0, p1))``,
    ``upper = (U, (q0, q1))``) are the affine ``l0 + l1 x`` and ``u0 + u1 x``. Each cell takes the
    argument active at its middle; at a cut rounded to the wrong side the other argument is used,
    which is below the max (above the min): the range only widens, soundly."""
    (L, (p0, p1)), (U, (q0, q1)) = lower, upper
    kinks = [(c - k0) / k1 for c, (k0, k1) in ((L, (p0, p1)), (U, (q0, q1))) if k1 != 0.0]
    cuts = sorted({x_lo, x_hi} | {x for x in kinks if x_lo < x < x_hi})
    out = []
    for x0, x1 in itertools.pairwise(cuts) if len(cuts) > 1 else [(x_lo, x_hi)]:
        mid = 0.5 * (x0 + x1)
        lo = (p0, p1) if p0 + p1 * mid > L else (L, 0.0)
        hi = (q0, q1) if q0 + q1 * mid < U else (U, 0.0)
        out.append((x0, x1, lo, hi))
    return out


def proven_disturbance(phys: StraightRoadPhysics) -> tuple[np.ndarray, np.ndarray, int]:
    """``(D (2,), attained (2,), boxes)``: the proven half-widths of the residual's box (plus
    ``FLOAT_ALLOWANCE``), the largest |r_i| attained at a point of the domain, and the boxes the
    proof took. Memoised per ``phys``; raises ``RuntimeError`` if the proof does not converge."""
    if phys not in _PROOFS:
        for name in ("v_c", "dt", "L"):
            if not (math.isfinite(getattr(phys, name)) and getattr(phys, name) > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {getattr(phys, name)!r}")
        lo, hi = phys.cells()
        seeds = phys.corners()
        # the affine form closes the frames' long sums in far fewer boxes (1 Hz: 325 against 27,713),
        # the mean-value form a single frame's (15 Hz: 2,041-6,951 boxes against 6,757-119,989)
        form = "affine" if phys.frames > 1 else "mean_value"
        r = prove_max_abs(phys._cell_residual, lo, hi, rel_tol=REL_TOL, seed_points=seeds, form=form)
        if not r.converged:
            raise RuntimeError(f"the residual's bound did not converge for {phys} ({r.boxes} boxes)")
        _PROOFS[phys] = (r.upper + FLOAT_ALLOWANCE, r.lower.copy(), int(r.boxes))
    D, attained, boxes = _PROOFS[phys]
    return D.copy(), attained.copy(), boxes
