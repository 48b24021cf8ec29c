"""Why a filter refuses an episode at reset: one sentence per alternative (``InfeasibleStartError``);
and how far a disturbance box is from having a design (``design_envelope``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .alternatives import BoundAlternative
from .sets import Box, EmptySetError

__all__ = ["design_envelope", "why_infeasible", "why_outside"]


def _name(a: BoundAlternative) -> str:
    return f"corridor {a.label!r}" if a.label else "the schedule"


def why_outside(alts: Sequence[BoundAlternative], x0: np.ndarray) -> str:
    """Why ``x0`` lies outside X_0 of every alternative: the components it violates, per alternative."""
    parts = []
    for a in alts:
        bad = [
            f"x0[{i}] = {x0[i]:.6g} not in [{a.raw_lb[0][i]:.6g}, {a.raw_ub[0][i]:.6g}]"
            for i in range(x0.shape[0])
            if not a.raw_lb[0][i] <= x0[i] <= a.raw_ub[0][i]
        ]
        parts.append(f"{_name(a)}: " + ", ".join(bad))
    return f"initial state {x0} is outside X_0 of every alternative: " + "; ".join(parts)


def why_infeasible(
    alts: Sequence[BoundAlternative],
    x0: np.ndarray,
    status: str,
    ts: float,
    horizon: int,
    no_path: dict[str, int] | None = None,
) -> str:
    """A one-paragraph reason naming the blocking step of every alternative (``ts`` in s, the
    Controller's ``horizon`` in steps); ``no_path[label]``: the first step at which no
    reference path exists for the tube in that alternative (``reference_path.py``)."""
    parts = []
    no_path = no_path or {}
    for a in alts:
        name = _name(a)
        if a.empty_at is not None:
            parts.append(f"{name} is narrower than the tube at step {a.empty_at} (t = {a.empty_at * ts:.1f} s)")
            continue
        if a.label in no_path:
            t = no_path[a.label]
            parts.append(f"{name}: no safe path exists for the tube: it is blocked at step {t} (t = {t * ts:.1f} s)")
            continue
        finite = [t for t in a.t_min.values() if t != math.inf]
        if not finite:
            parts.append(f"{name}: no terminal set is admissible at any step (the road ends blocked)")
        elif min(finite) > horizon:
            t = min(finite)
            parts.append(
                f"{name}: no terminal set is admissible before step {t} (t = {t * ts:.1f} s), beyond "
                f"the Controller's horizon of {horizon} steps"
            )
        else:
            parts.append(f"{name}: the Controller MPC is infeasible from x0")
    return f"no verified safe continuation from the initial state {x0} (last solver status {status}): " + "; ".join(
        parts
    )


def design_envelope(attempt, D: np.ndarray, steps: int = 7) -> tuple[float, np.ndarray]:
    """``(alpha, per)``: the largest alpha in [0, 1] (bisection, ``steps`` designs) for which
    ``attempt(Box.symmetric(alpha D))`` finds a design, and per component i the largest share of
    ``D_i`` with a design while the others are at ``alpha D`` (0 where none is found)."""

    def works(d: np.ndarray) -> bool:
        try:
            attempt(Box.symmetric(d))
            return True
        except EmptySetError:
            return False

    def bisect(make) -> float:
        lo_a, hi_a = 0.0, 1.0
        for _ in range(steps):
            mid = 0.5 * (lo_a + hi_a)
            lo_a, hi_a = (mid, hi_a) if works(make(mid)) else (lo_a, mid)
        return lo_a

    D = np.asarray(D, float)
    alpha = bisect(lambda a: a * D)
    per = np.zeros(D.size)
    for i in range(D.size):

        def one(a: float, i: int = i) -> np.ndarray:
            d = alpha * D
            d[i] = max(a, alpha) * D[i]
            return d

        per[i] = bisect(one) if alpha > 0 else 0.0
    return alpha, per
