"""The Supervisor and the Controller as two roles over one set of problems.

Per terminal set the filter holds two condensed MPCs (``mpc.py``): the Supervisor's (horizon N,
state 0 at step k + 1, from x̂_{k+1}) and the Controller's (horizon L_ctl = N - 1 by default,
state 0 at step k, from x_k). What differs between the filters is what the problems are made of
(``_problem_data``: tube or nominal, which input sets, which terminal cost) and which stages carry
the per-step constraints (``_sup_stages``, ``_ctl_stages``); how a role tries its pairs and
accepts a plan is the same for all (``_try``): the first verified answer, checked between samples
too where the schedule asks for it, within the time budget.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .mpc import CondensedMPC, MPCSolution
from .plan_book import Plan
from .qp import QPBackend
from .reference_path import PATH, ReferencePath

if TYPE_CHECKING:
    from .between import BetweenSamples
    from .design import RSCADesign

__all__ = ["PlanningRoles"]

ROLES = ("supervisor", "controller")


class PlanningRoles:
    """The problem half of a filter (see the module docstring); state lives on the filter."""

    _mpc_class: type[CondensedMPC] = CondensedMPC  # the problems' class (a seam for tests)
    design: RSCADesign
    solver: Any
    N: int
    _L_ctl: int
    _sup_stages: tuple[int, int]
    _ctl_stages: tuple[int, int]
    _sup: dict[str | None, CondensedMPC]
    _ctl: dict[str | None, CondensedMPC]
    _between: BetweenSamples | None
    _alts: list
    _psi: np.ndarray
    _paths: dict[str, ReferencePath]

    def _problem_data(self, terminal: str | None) -> tuple[dict, Any, Any, np.ndarray]:
        """``(common, u_supervisor, u_controller, P)`` for the problems ending in ``terminal``."""
        raise NotImplementedError

    def _backend(self, role: str) -> str | QPBackend:
        return self.solver if isinstance(self.solver, str) else self.solver(role)

    def _problems(self, terminal: str | None) -> tuple[CondensedMPC, CondensedMPC]:
        """The Supervisor's and the Controller's problem ending in ``terminal`` (built on first use)."""
        if terminal not in self._sup:
            d = self.design
            common, u_sup, u_ctl, P = self._problem_data(terminal)
            for role, horizon, box, stages, store in (
                ("supervisor", self.N, u_sup, self._sup_stages, self._sup),
                ("controller", self._L_ctl, u_ctl, self._ctl_stages, self._ctl),
            ):
                store[terminal] = self._mpc_class(
                    d.model, horizon, d.Q, d.R, P, box, **common, stages=stages, solver=self._backend(role)
                )
        return self._sup[terminal], self._ctl[terminal]

    def _solve(
        self, role: str, i: int, terminal: str | None, x_init: np.ndarray, k: int
    ) -> tuple[MPCSolution | None, str]:
        """One attempt of ``role`` at step k in alternative i with ``terminal``; ``None`` if the
        pair is not admissible (no QP solved)."""
        a = self._alts[i]
        sup = role == "supervisor"
        mpc = self._problems(terminal)[0 if sup else 1]
        first, count = self._sup_stages if sup else self._ctl_stages
        base = k + 1 if sup else k  # the step of the plan's state 0
        end = base + mpc.L  # the step of the plan's last state
        if end < a.t_min[terminal]:
            return None, "inadmissible"
        s0 = base + first
        lb = a.stage_lb[s0 : s0 + count]
        ub = a.stage_ub[s0 : s0 + count]
        psi = self._psi[base : base + mpc.L]
        shift = self._paths[a.label].r[end] if terminal == PATH else None  # x̄_L ∈ r_end ⊕ Ω
        return mpc.solve(x_init, lb, ub, psi, shrunk=True, terminal_shift=shift), ""

    def _plan_between_ok(self, role: str, i: int, sol: MPCSolution, k: int) -> bool:
        """A verified plan of ``role`` at step k in alternative i also holds between its samples."""
        a = self._alts[i]
        base = k + 1 if role == "supervisor" else k
        x_bar, u_bar = sol.x_bar, sol.u_bar
        assert self._between is not None and x_bar is not None and u_bar is not None
        L = u_bar.shape[0]
        return self._between.plan_ok(
            x_bar[:L],
            u_bar,
            self._psi[base : base + L],
            a.between_lb[base : base + L],
            a.between_ub[base : base + L],
            from_backup=role == "supervisor",
        )

    def _try(self, role: str, combos, x_init: np.ndarray, k: int, budget: list) -> tuple[Plan | None, str, int]:
        """The first verified plan over ``combos``; returns (plan, last status, QPs solved).

        ``budget = [seconds used, limit or None]`` is shared by the step's attempts; past the
        limit the result is a time-out, never a plan found late."""
        status, solves = "inadmissible", 0
        for i, term in combos:
            if budget[1] is not None and budget[0] > budget[1]:
                return None, "timeout", solves
            sol, _ = self._solve(role, i, term, x_init, k)
            if sol is None:
                continue
            solves += 1
            budget[0] += sol.solve_time_s
            status = sol.status
            if sol.feasible and self._between is not None and not self._plan_between_ok(role, i, sol, k):
                status = "unverified"  # it would leave the corridor between two samples
                continue
            if sol.feasible:
                if budget[1] is not None and budget[0] > budget[1]:
                    return None, "timeout", solves
                return Plan(k, sol, role, self._alts[i].label, term), status, solves
        return None, status, solves
