"""The tube filter's checks between samples (continuous-time safety, ``intersample.py``).

With a schedule whose ``between`` names a state component c (e_y for lane keeping), the RSCA
verifies, besides the sampling instants, that c stays inside the interval bounds
``I_t = [max(lb_t, lb_{t+1}), min(ub_t, ub_{t+1})]`` over every step ``[t, t + ts]`` it applies or
plans:

- the agent's step ``[k, k+1]`` from the known ``x_k`` under ``u_o`` (the Supervisor's pre-check),
  for every disturbance in D;
- every stage of every verified plan: the nominal values at the instants of the step, moved in
  by the tube's reach ``h_S(±v_j)`` (S = Z ⊕ D for stage 0 of a Supervisor plan, where the backup
  step starts from, Z elsewhere), the disturbance's share and the remainder between instants;
- every step of the Theorem's candidate, its extension by the terminal law included.

A plan that fails is *unverified* (the next pair is tried; a Supervisor plan that fails is a
detection, a Controller plan that fails leaves the candidate). The QPs do not see these
conditions; they are posed with their bounds on c moved in by ``room`` (the largest tightening
beyond the tube's own reach at the samples, plus ``BETWEEN_ROOM``), so that their plans pass.
"""

from __future__ import annotations

import numpy as np

from .fast import Kernels
from .intersample import InterSample
from .mpc import ARITHMETIC_MARGIN

__all__ = ["BETWEEN_ROOM", "BetweenSamples", "between_checks", "between_room"]

BETWEEN_ROOM = 0.03  # m: extra room for the bulge of a plan between its samples (e_y ~ 0.1 rad x vx ts)


class BetweenSamples:
    """Continuous-time verification of component ``component`` for one design (see the module docstring)."""

    def __init__(self, design, component: int, kernels: Kernels | None = None) -> None:
        self.c: int = int(component)
        self._kernels = kernels  # the compiled checks (``fast.kernels()``), or None: the numpy reference below
        self.motion = InterSample(design.model, design.X, design.U, design.psi_bound, component)
        D = design.D

        def support_z(V: np.ndarray) -> np.ndarray:
            return design.Z.support(V)

        def support_zd(V: np.ndarray) -> np.ndarray:
            return design.Z.support(V) + V @ (0.5 * (D.lb + D.ub)) + np.abs(V) @ (0.5 * (D.ub - D.lb))

        # (up, down) per instant with the arithmetic margin: error in Z, or in Z ⊕ D (stage 0 of a backup)
        self.up_z, self.down_z = (t + ARITHMETIC_MARGIN for t in self.motion.tightening(design.K, support_z, D))
        self.up_zd, self.down_zd = (t + ARITHMETIC_MARGIN for t in self.motion.tightening(design.K, support_zd, D))
        # the agent's own step: x_k known, only the disturbance's share and the remainder
        dhi, dlo = max(float(D.ub[component]), 0.0), max(float(-D.lb[component]), 0.0)
        r = self.motion.remainder + ARITHMETIC_MARGIN
        self.up_x = self.motion.dfrac * dhi + r
        self.down_x = self.motion.dfrac * dlo + r
        zb = design.Z_box
        self.room_up = float(np.max(self.up_zd) - zb.ub[component]) + BETWEEN_ROOM
        self.room_down = float(np.max(self.down_zd) + zb.lb[component]) + BETWEEN_ROOM

    def step_ok(self, x: np.ndarray, u: np.ndarray, psi: np.ndarray, lo: float, hi: float) -> bool:
        """The step from the known state ``x`` under ``u`` stays in ``[lo, hi]`` for every d in D."""
        kern = self._kernels
        if kern is not None:
            return kern.step_ok(self.motion.C, x, u, psi, self.up_x, self.down_x, lo, hi)
        y = self.motion.C @ np.concatenate([x, u, psi])
        # max / min: one reduction each (NaN propagates and fails both comparisons)
        return bool((y + self.up_x).max() <= hi and (y - self.down_x).min() >= lo)

    def plan_ok(
        self,
        x: np.ndarray,
        u: np.ndarray,
        psi: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        from_backup: bool,
    ) -> bool:
        """Stages ``x (L, n)``, ``u (L, m)``, ``psi (L, p)`` of a tube plan inside ``lo``, ``hi`` (L,)
        between their samples; ``from_backup``: stage 0's error lies in Z ⊕ D (a Supervisor plan)."""
        kern = self._kernels
        if kern is not None:
            up0, down0 = (self.up_zd, self.down_zd) if from_backup else (self.up_z, self.down_z)
            return kern.plan_ok(self.motion.C, x, u, psi, lo, hi, self.up_z, self.down_z, up0, down0)
        y = self.motion.values(x, u, psi)  # (L, n_sub + 1)
        top, bottom = y + self.up_z, y - self.down_z
        if from_backup:
            top[0], bottom[0] = y[0] + self.up_zd, y[0] - self.down_zd
        # per stage the largest and smallest value against its interval (NaN fails both)
        return bool(np.all(top.max(axis=1) <= hi) and np.all(bottom.min(axis=1) >= lo))


_CHECKS: dict[tuple[str, int, bool], BetweenSamples] = {}  # per design content and component, this process


def between_checks(design, component: int, kernels: Kernels | None = None) -> BetweenSamples:
    """The ``BetweenSamples`` of ``design`` on the path of ``kernels`` (a filter's: compiled, or
    None for the numpy reference), memoised by the design's fingerprint, which covers the model,
    X, U, Psi, K, Z and D the checks are made of, and by the path (the lockstep tests run both)."""
    key = (design.fingerprint, int(component), kernels is not None)
    chk = _CHECKS.get(key)
    if chk is None:
        chk = _CHECKS[key] = BetweenSamples(design, component, kernels)
    return chk


def between_room(design, component: int) -> tuple[float, float]:
    """``(up, down)`` (state units): how far the filter moves the stage bounds of ``component`` in
    for plans to hold between samples; it depends on the model, X, U, Psi, K, Z and D only (not on
    the terminal sets), so ``design_tube_mpc`` can place terminal bands inside it (no check runs:
    the numpy path, so designing never loads numba)."""
    chk = BetweenSamples(design, component)
    return chk.room_up, chk.room_down
