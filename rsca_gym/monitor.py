"""A runtime monitor of the shield's assumptions: did the world stay within what the guarantee assumes?

The RSCA's guarantee is conditional: *no constraint violation while the model holds*, i.e. while
every one-step residual ``d_k = x_{k+1} - (A x_k + B u_k + E psi_k)`` lies in the design's box D
and every obstacle stays inside its predicted occupancy (its declared speed range and lane). On
the built-in env both hold by construction (D is the env's own disturbance box); on another env
(highway-env) D is a measured bound and vehicles follow their own logic, so the assumptions can
fail, and the shield must say so rather than certify silently.

A step that follows a plan made earlier (a backup, or the Theorem's candidate) relies on a
second residual too: the one against the preview *that plan* was made with, which differs from
this step's where the adapter re-anchors the preview every step (the racetrack). With the plan's
nominal step ``(x̄_k, ū_k, x̄_{k+1})`` (``Decision.nominal``) it is
``x_{k+1} - x̄_{k+1} - A (x_k - x̄_k) - B (u_k - ū_k)``: the tube's error moves by
``e_{k+1} = A_K e_k + d`` exactly when this lies in D, so it is checked against D as well.

The plans and the tube also assume that the env does not move between two steps: the state the
wrapper reads at step k must be the one it read after step k-1 (or at reset). A state changed in
between (by a script, another wrapper, a debugger) is reported too (``state_gap``), because a
backup or a candidate step relies on ``x_k`` lying in its plan's tube.

``AssumptionMonitor.check`` runs after every shielded step (``SafetyWrapper`` calls it) and
returns whether this step breached an assumption; the wrapper reports it as
``info["shield"]["assumption_breach"]`` and counts breaches per episode. A residual counts as
outside D only beyond ``ARITHMETIC_MARGIN`` (1e-9), the rounding the shield itself tolerates, so
a vertex disturbance of the built-in env is not a breach. Like Gymnasium's ``PassiveEnvChecker``
it warns once per kind (``warn=True``) and can raise instead (``raise_on_breach=True``).
"""

from __future__ import annotations

import warnings

import numpy as np

from .design import RSCADesign
from .mpc import ARITHMETIC_MARGIN

__all__ = ["AssumptionBreachError", "AssumptionMonitor"]


class AssumptionBreachError(RuntimeError):
    """Raised by a monitor with ``raise_on_breach=True`` when an assumption of the guarantee fails."""


class AssumptionMonitor:
    """Checks one step at a time that the residual lies in D and obstacles in their predictions.

    Attributes after each ``check``: ``last_residual`` (n,) and ``last_excess`` (how far outside D,
    per component, 0 inside), ``last_plan_residual`` (n,) (against the followed plan's preview;
    ``None`` on a step with a plan of its own), ``breaches`` (count since ``reset``).
    """

    def __init__(self, tol: float = ARITHMETIC_MARGIN, warn: bool = True, raise_on_breach: bool = False) -> None:
        if not tol >= 0:
            raise ValueError(f"tol must be >= 0, got {tol!r}")
        self.tol, self.warn, self.raise_on_breach = float(tol), bool(warn), bool(raise_on_breach)
        self._warned: set[str] = set()
        self.breaches = 0
        self.last_residual: np.ndarray | None = None
        self.last_plan_residual: np.ndarray | None = None
        self._design_fp: str | None = None  # the design the cached [A B E] and D belong to

    def reset(self) -> None:
        self.breaches = 0
        self.last_residual = None
        self.last_plan_residual = None

    @property
    def last_excess(self) -> np.ndarray | None:
        """How far the last residual lay outside D, per component (0 inside; NaN stays NaN)."""
        r = self.last_residual
        if r is None:
            return None
        return self._excess(r)

    def _excess(self, r: np.ndarray) -> np.ndarray:
        return np.maximum(np.maximum(r - self._D_ub, self._D_lb - r), 0.0)

    def _outside(self, r: np.ndarray) -> bool:
        """``r`` outside D by more than ``tol`` in some component (a NaN counts as outside)."""
        tol = self.tol
        # r_i - ub_i <= tol and lb_i - r_i <= tol for every i, in plain floats (four comparisons
        # are cheaper than numpy calls); a NaN fails both comparisons
        return not all(v - hi <= tol and lo - v <= tol for v, (lo, hi) in zip(r.tolist(), self._D_bounds, strict=True))

    def _bind(self, design: RSCADesign) -> None:
        """Cache ``[A B E]`` and D of ``design`` (keyed by its fingerprint: its whole content)."""
        if design.fingerprint != self._design_fp:
            m = design.model
            self._ABE = np.hstack([m.A, m.B, m.E])
            self._D_lb, self._D_ub = design.D.lb, design.D.ub
            self._D_bounds = list(zip(design.D.lb.tolist(), design.D.ub.tolist(), strict=True))
            self._w = np.empty(m.n + m.m + m.p)
            self._nm = (m.n, m.n + m.m)
            self._design_fp = design.fingerprint

    def residual(
        self, design: RSCADesign, x_k: np.ndarray, u_k: np.ndarray, psi_k: np.ndarray, x_next: np.ndarray
    ) -> np.ndarray:
        """``x_{k+1} - (A x_k + B u_k + E psi_k)`` in the design's model (one product with [A B E])."""
        self._bind(design)
        w = self._w
        i, j = self._nm
        w[:i], w[i:j], w[j:] = x_k, u_k, psi_k
        return np.asarray(x_next, float) - self._ABE @ w

    def plan_residual(
        self, design: RSCADesign, x_k: np.ndarray, u_k: np.ndarray, nominal, x_next: np.ndarray
    ) -> np.ndarray:
        """``x_{k+1} - x̄_{k+1} - A (x_k - x̄_k) - B (u_k - ū_k)`` with ``nominal = (x̄_k, ū_k, x̄_{k+1})``:
        the residual against the preview of the plan the step follows (module docstring)."""
        xb, ub, xb1 = nominal
        m = design.model
        return (
            (np.asarray(x_next, float) - xb1)
            - m.A @ (np.asarray(x_k, float) - xb)
            - m.B @ (np.asarray(u_k, float) - ub)
        )

    def check(
        self,
        design: RSCADesign,
        x_k: np.ndarray,
        u_k: np.ndarray,
        psi_k: np.ndarray,
        x_next: np.ndarray,
        occupancy_breach: bool = False,
        preview_breach: bool = False,
        nominal: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        *,
        state_gap: bool = False,
    ) -> bool:
        """True if this step left the assumptions: the residual outside D (beyond ``tol``), the
        residual against the followed plan's preview outside D (``nominal``: ``Decision.nominal``,
        for a backup or a candidate step), an obstacle outside its predicted occupancy
        (``occupancy_breach``, from the adapter), a preview entry a plan's tail relies on
        outside the design's Psi (``preview_breach``), or a state ``x_k`` that is not the one read
        after the previous step (``state_gap``: the env moved between two steps, behind the
        shield's back; the tube and the plans assume it does not)."""
        r = self.residual(design, x_k, u_k, psi_k, x_next)
        self.last_residual = r
        off = self._outside(r)
        rp = None if nominal is None else self.plan_residual(design, x_k, u_k, nominal, x_next)
        self.last_plan_residual = rp
        plan_off = rp is not None and self._outside(rp)
        if not off and not plan_off and not occupancy_breach and not preview_breach and not state_gap:
            return False
        kinds = []
        if off:
            kinds.append(
                f"the one-step model residual {np.array2string(r, precision=4)} left D by {self._excess(r).max():.3g}"
            )
        if plan_off:
            assert rp is not None
            kinds.append(
                f"the residual {np.array2string(rp, precision=4)} against the preview of the plan this step "
                f"follows (a backup or the Theorem's candidate) left D by {self._excess(rp).max():.3g}"
            )
        if occupancy_breach:
            kinds.append("an obstacle left its predicted occupancy (its declared speed range or lane)")
        if preview_breach:
            kinds.append("the road's preview left the Psi the terminal sets are robust to")
        if state_gap:
            kinds.append("the state changed between the last step and this one (behind the shield's back)")
        if not kinds:
            return False
        self.breaches += 1
        message = "assumption breach: " + "; ".join(kinds) + " (the shield's guarantee does not cover this step)"
        if self.raise_on_breach:
            raise AssumptionBreachError(message)
        for kind in (
            "residual" if off else None,
            "plan residual" if plan_off else None,
            "occupancy" if occupancy_breach else None,
            "preview" if preview_breach else None,
            "state" if state_gap else None,
        ):
            if self.warn and kind is not None and kind not in self._warned:
                self._warned.add(kind)
                warnings.warn(message, stacklevel=3)
        return True
