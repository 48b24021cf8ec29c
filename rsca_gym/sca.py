"""The non-robust SCA baselines (Nezami 2021) and their readings, for the reproduction experiments.

Nominal model, no tube, no tightening, no terminal set (unless read so), the open-loop backup
``ū*_{0|k-1}``. The readings (``scripts/sca_readings.py``; the defaults are the paper's):
``controller_x0`` "free" (``x_0 = x_k`` unconstrained, ``SCA``) or "fixed" (``x_k ∈ X_k``
required, ``SCAx0``); ``controller_horizon`` (default N - 1); ``backup_step``: the backup applies
input ``backup_step`` of the last Supervisor plan (0: ``ū*_{0|k-1}``, 1: the off-by-one reading
``ū*_{1|k-1}``); ``nominal_terminal``: the plans end in the design's terminal sets too. The SCAs
have no Theorem candidate: a Controller without a verified plan is a Controller failure (the
paper's measure), and they check the sampling instants only.
"""

from __future__ import annotations

import numpy as np

from .design import RSCADesign
from .plan_book import Plan
from .safety_filter import SafetyFilter

__all__ = ["SCAFilter"]


class SCAFilter(SafetyFilter):
    """The SCA (``controller_x0="free"``) or its literal reading (``"fixed"``, ``SCAx0``)."""

    robust = False

    def __init__(
        self,
        design: RSCADesign,
        *,
        controller_x0: str = "free",
        backup_step: int = 0,
        nominal_terminal: bool = False,
        **kwargs,
    ) -> None:
        if controller_x0 not in ("free", "fixed"):
            raise ValueError(f"controller_x0 must be 'free' or 'fixed', got {controller_x0!r}")
        if backup_step not in (0, 1):
            raise ValueError(f"backup_step must be 0 (the paper) or 1, got {backup_step!r}")
        self.controller_x0, self.backup_step, self.nominal_terminal = controller_x0, backup_step, nominal_terminal
        self._with_terminal = bool(nominal_terminal)
        super().__init__(design, **kwargs)

    def _stage_windows(self) -> tuple[tuple[int, int], tuple[int, int]]:
        end = 1 if self.nominal_terminal else 0  # with a terminal set the last state is not a stage
        ctl = (1, self._L_ctl - end) if self.controller_x0 == "free" else (1, self._L_ctl - 1 - end)
        return (1, self.N - end), ctl

    def _problem_data(self, terminal: str | None):
        d = self.design
        T = None if terminal is None else d.terminal_sets[terminal]
        return dict(initial_set=None, terminal_set=T), d.U, d.U, (d.Q if T is None else d.P)

    def _feedback(self, plan_u: np.ndarray, plan_x: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The open-loop ``ū`` (no tube)."""
        return plan_u.copy()

    def _backup_index(self, plan: Plan) -> int:
        return self.backup_step if plan.role == "supervisor" else 0

    def _controller_pairs(self, combos, x_k: np.ndarray, k: int):
        if self.controller_x0 != "fixed":
            return combos
        a = self._alts  # the literal SCA Controller: x̃_0 = x_k must lie in X_k
        return [c for c in combos if np.all(x_k >= a[c[0]].raw_lb[k]) and np.all(x_k <= a[c[0]].raw_ub[k])]
