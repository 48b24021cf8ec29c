"""Why a filter refuses an episode at reset: one sentence per alternative (``InfeasibleStartError``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .alternatives import BoundAlternative

__all__ = ["why_infeasible", "why_outside"]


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
