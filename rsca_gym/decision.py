"""What a safety filter decides at one step (``Decision``) and its per-episode counters (``FilterStats``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .mpc import MPCSolution

__all__ = ["MODES", "Decision", "FilterStats"]

MODES = ("operating", "backup", "controller")


@dataclass(slots=True)
class Decision:
    """What the filter decided at one step (inputs in physical units, e.g. rad).

    ``mode``: "operating" (u_o certified and applied), "backup" (detection: the backup input),
    or "controller" (the Controller MPC drives). ``feasible``: the problem that produced
    ``u_applied`` was solved and verified. ``solution``/``plan``: the verified plan behind the
    applied input (the Supervisor plan if certified, the plan the backup comes from on a
    detection, the Controller plan in controller mode); ``plan_role`` ("supervisor" |
    "controller"), ``plan_step`` (the step it was made at), ``terminal`` and ``corridor`` (the
    terminal set and the alternative's label it used) describe it. A Supervisor plan made at
    step j predicts ``plan[i]`` at step j + 1 + i, a Controller plan at step j + i.
    ``qp_solves``: QPs solved this step. ``candidate``: no QP gave a verified plan this step
    (infeasible, unverified, an error or a time-out: ``solver_status`` says which) and the input is
    the Theorem's candidate, the plan behind ``solution`` shifted to this step (past its end, its
    terminal law), verified again against the current schedule (``plan_book.py``).
    ``nominal``: ``(x̄_k, ū_k, x̄_{k+1})`` of the earlier plan the applied input follows (a backup or
    a candidate; ``None`` for a plan made at this step). The tube's step relies on the residual
    against the preview that plan was made with, ``x_{k+1} - x̄_{k+1} - A (x_k - x̄_k) - B (u - ū_k)``,
    which the monitor checks (``AssumptionMonitor.check``).
    """

    mode: str
    detection: bool
    u_operating: np.ndarray
    u_applied: np.ndarray
    feasible: bool
    solver_status: str
    solve_time_s: float
    solution: MPCSolution | None = None
    clipped: bool = False
    controller_failure: bool = False
    plan_role: str | None = None
    plan_step: int | None = None
    terminal: str | None = None
    corridor: str | None = None
    qp_solves: int = 0
    candidate: bool = False
    nominal: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_plan(
        cls,
        mode: str,
        u_o: np.ndarray,
        u: np.ndarray,
        status: str,
        t: float,
        plan,
        clipped: bool,
        solves: int,
        *,
        detection: bool = False,
        candidate: bool = False,
        nominal: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> Decision:
        """The Decision of a step whose input ``u`` follows the verified ``plan`` (a ``plan_book.Plan``)."""
        return cls(
            mode,
            detection,
            u_o,
            u,
            True,
            status,
            t,
            plan.sol,
            clipped,
            plan_role=plan.role,
            plan_step=plan.k,
            terminal=plan.terminal,
            corridor=plan.corridor,
            qp_solves=solves,
            candidate=candidate,
            nominal=nominal,
        )

    @property
    def intervened(self) -> bool:
        return self.mode != "operating"

    @property
    def plan(self) -> np.ndarray | None:
        """Predicted nominal states ``(L+1, n)`` of the plan behind this decision (or ``None``)."""
        return None if self.solution is None else self.solution.x_bar


@dataclass
class FilterStats:
    """Counters over the current episode."""

    steps: int = 0
    detections: int = 0
    controller_failures: int = 0
    timeouts: int = 0  # steps whose solver status is "timeout" (the time budget ran out)
    qp_solves: int = 0
    mode_steps: dict = field(default_factory=lambda: {m: 0 for m in MODES})
    first_detection_step: int | None = None
