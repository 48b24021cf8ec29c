"""The plan book: the last verified plan, and the Theorem's candidate made from it without a QP.

A verified plan (``Plan``) is the nominal inputs ``ū_0..ū_{L-1}`` and states ``x̄_0..x̄_L`` of one
tube MPC answer, made at step ``k`` by the Supervisor (its state 0 is at step ``k + 1``) or by
the Controller (state 0 at step ``k``), in one alternative of the schedule and ending in one
terminal set. The Theorem's candidate at a later step ``k' = base + j`` is that plan shifted by
``j``: the input ``ū_j + K (x_k' - x̄_j)``. Past the plan's end the candidate goes on with the
terminal law of its terminal set, ``ū = K (x̄ - x_sr) + F psi`` and ``x̄+ = A x̄ + B ū + E psi``
(for a reference path, ``ū = v_t + K (x̄ - r_t)``: ``reference_path.py`` gives its proof).

Why the candidate is safe for as long as the episode runs, with no QP ever solved (exact
arithmetic; the floating-point part is below):

- the tube: the plan's error ``e = x - x̄`` lies in Z at every step after the one the plan
  starts from (``A_K Z ⊕ D ⊆ Z``; after a backup step ``A_K (Z ⊕ D) ⊕ D ⊆ Z``, the Corollary);
- inside the plan: ``x̄_j ∈ X_t ⊖ Z`` and ``ū_j ∈ U ⊖ KZ`` were verified when it was solved, so
  ``x = x̄ + e ∈ X_t`` and ``u = ū + K e ∈ U``;
- past its end: ``x̄_L ∈ X_N`` (the terminal set, admissible from the plan's end step on, so
  ``X_N ⊆ X_τ ⊖ Z`` for all later τ); with ``q = x̄ - x_sr`` the terminal law gives
  ``q+ = A_K q + (E + B F) psi + (A - I) x_sr``, a disturbance in the set the terminal set is
  robust to (``D ⊕ (E + B F) Psi ⊕ (A - I) x_sr`` contains it, as 0 ∈ D), so ``x̄`` stays in
  X_N, hence in ``X_t ⊖ Z``, and ``ū`` lies in ``(U ⊖ KZ) ⊖ KD`` (the terminal conditions of
  ``design.verify_design``).

In floating point every candidate step is *verified* before it is used, exactly as a QP answer
is: each state it still relies on must lie in the current ``X_t ⊖ Z`` and each input in
``U ⊖ KZ`` with ``ARITHMETIC_MARGIN`` to spare, under the schedule bound now (a refreshed
schedule may only grow, so a refresh never invalidates a candidate; one that shrinks X_t for
planned steps does, and is then reported as a Controller failure). The extension also needs the
preview of each step inside Psi; a preview outside it fails the verification.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .alternatives import BoundAlternative
from .mpc import ARITHMETIC_MARGIN, MPCSolution
from .reference_path import PATH

__all__ = ["Plan", "TerminalLaw", "candidate_step", "next_nominal"]


@dataclass(slots=True)
class Plan:
    """A verified plan made at step ``k`` by ``role`` in alternative ``corridor`` ending in ``terminal``.

    ``ext_x`` / ``ext_u``: the candidate's extension past the plan's end by the terminal law
    (states x̄_{L+1}, ... and inputs ū_L, ...), computed on first use.
    """

    k: int
    sol: MPCSolution
    role: str
    corridor: str
    terminal: str | None
    ext_x: list = field(default_factory=list)
    ext_u: list = field(default_factory=list)

    @property
    def x_bar(self) -> np.ndarray:
        x = self.sol.x_bar
        assert x is not None  # a plan is a verified (feasible) solution
        return x

    @property
    def u_bar(self) -> np.ndarray:
        u = self.sol.u_bar
        assert u is not None
        return u

    @property
    def base(self) -> int:
        """The step of the plan's state 0."""
        return self.k + 1 if self.role == "supervisor" else self.k


def next_nominal(plan: Plan, k: int) -> np.ndarray:
    """x̄ of step ``k + 1`` on ``plan`` (n,): where its nominal step k -> k + 1 lands (a stored state,
    or the extension ``candidate_step`` computed up to step k + 1)."""
    j = k - plan.base + 1
    L = plan.u_bar.shape[0]
    return plan.x_bar[j] if j <= L else plan.ext_x[j - L - 1]


class TerminalLaw:
    """``u = K (x - x_sr) + F psi`` of each terminal set, ``u = v_t + K (x - r_t)`` of a reference
    path (``paths[corridor]``, ``reference_path.py``), and the nominal step it drives."""

    __slots__ = ("A", "B", "E", "F", "K", "paths", "refs")

    def __init__(self, A, B, E, K, F, refs: dict[str, np.ndarray], paths: dict | None = None) -> None:
        self.A, self.B, self.E, self.K, self.F, self.refs = A, B, E, K, F, refs
        self.paths: dict = {} if paths is None else paths

    def step(
        self, x: np.ndarray, terminal: str, psi: np.ndarray, t: int = 0, corridor: str = ""
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(ū, x̄+)`` from the nominal state ``x (n,)`` at step ``t`` with the preview ``psi (p,)``."""
        if terminal == PATH:
            path = self.paths[corridor]
            u = path.v[t] + self.K @ (x - path.r[t])
        else:
            u = self.K @ (x - self.refs[terminal])
            if self.F is not None:
                u = u + self.F @ psi
        return u, self.A @ x + self.B @ u + self.E @ psi


def _inside(v: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> bool:
    """``lb + margin <= v <= ub - margin`` elementwise (NaN fails)."""
    return bool(np.all(v - lb >= ARITHMETIC_MARGIN) and np.all(ub - v >= ARITHMETIC_MARGIN))


def candidate_step(
    plan: Plan,
    k: int,
    alt: BoundAlternative,
    law: TerminalLaw,
    psi: np.ndarray,
    psi_bound: tuple[float, float],
    u_lb: np.ndarray,
    u_ub: np.ndarray,
    between: Callable[[np.ndarray, np.ndarray, int, bool], bool] | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The candidate's nominal ``(ū_j, x̄_j)`` at step ``k`` (``j = k - plan.base``), or ``None``.

    ``alt``: the plan's alternative as bound now (its ``tight_lb/ub`` are X_t ⊖ Z by absolute
    step); ``psi (T_pad, p)``: the bound preview; ``u_lb``, ``u_ub``: U ⊖ KZ. ``None`` when the
    plan does not reach step k, its terminal set is no longer admissible at its end, or any state
    or input the candidate still relies on (from step k to its next state) fails verification.
    The whole rest of the stored plan is re-verified against the current schedule.
    ``between(x̄, ū, t, from_backup)``: the continuous-time check of the step ``[t, t + ts]``
    (``between.py``), applied to every step verified here; ``None`` under sampled semantics.
    """
    j = k - plan.base
    u_bar, x_bar = plan.u_bar, plan.x_bar
    L = u_bar.shape[0]
    if j < 0 or plan.terminal is None or plan.terminal not in alt.t_min:
        return None  # (a reference path dropped since: the preview changed)
    if alt.t_min[plan.terminal] > plan.base + L:
        return None
    T_pad = alt.tight_lb.shape[0]
    # the stored part still ahead: stage states j..L-1 (steps k..base+L-1) and inputs j..L-1
    for i in range(j, L):
        t = plan.base + i
        if t >= T_pad or not _inside(x_bar[i], alt.tight_lb[t], alt.tight_ub[t]):
            return None
        if not _inside(u_bar[i], u_lb, u_ub):
            return None
        if between is not None and not between(x_bar[i], u_bar[i], t, plan.role == "supervisor" and i == 0):
            return None
    # the extension up to step k + 1: x̄_{j+1}, where this step's input takes the nominal state,
    # is verified as a stage state too
    lo, hi = psi_bound
    xs, us = plan.ext_x, plan.ext_u
    while L + len(us) <= j + 1:
        i = L + len(us)
        t = plan.base + i
        x = x_bar[L] if not xs else xs[-1]
        p = psi[t]
        if t + 1 >= T_pad or (plan.terminal != PATH and not np.all((p >= lo) & (p <= hi))):
            return None  # a path absorbs the preview exactly; a fixed set is robust to Psi only
        if not _inside(x, alt.tight_lb[t], alt.tight_ub[t]):
            return None
        u, x_next = law.step(x, plan.terminal, p, t, plan.corridor)
        if not _inside(u, u_lb, u_ub):
            return None
        if between is not None and not between(x, u, t, False):
            return None
        us.append(u)
        xs.append(x_next)
    if j < L:
        return u_bar[j], x_bar[j]
    i = j - L
    return us[i], (x_bar[L] if i == 0 else xs[i - 1])
