"""Switching between two designs in Controller mode: where it is certain to succeed.

A filter of design B reset at the current state ``x`` (``SafetyFilter.reset``) starts B's
Controller from a verified plan, which restarts the Theorem's candidate there: the sound band
switch of highway-v0's speed ladder (``HighwayEnvAdapter.propose_episode``). The reset succeeds
exactly where B's Controller QP has a verified plan from ``x``. That set is convex: plans are
linear in ``x`` and the constraints they meet are linear, so a convex combination of plans from
two states is a plan from their combination meeting the same (shrunk) bounds. Hence if the reset
succeeds at every vertex of a convex set S, it succeeds everywhere in S.

``switch_failures(src, dst, schedule)`` checks this for S = each terminal set of design ``src``:
the states a ``src`` filter's plans end in, and where its terminal law keeps the state. An empty
result means that a car whose state is in a terminal set of ``src`` can always switch to ``dst``
from Controller mode (while its other conditions hold, e.g. highway-v0's speed in both bands):
what braking through a ladder of designs needs (``docs/highway_v0_design.md``, step 5). The
vertices are pushed outwards by a relative ``expand`` before they are tried, so their rounding
cannot hide a failure.
"""

from __future__ import annotations

import numpy as np

from .design import RSCADesign
from .rsca import RSCAFilter
from .schedule import ConstraintSchedule, InfeasibleStartError

__all__ = ["switch_failures"]


def switch_failures(
    src: RSCADesign, dst: RSCADesign, schedule: ConstraintSchedule, expand: float = 1e-9, *, tube: bool = False
) -> list[tuple[str, np.ndarray]]:
    """The ``(terminal set name, vertex)`` of ``src``'s terminal sets from which a filter of ``dst``
    under ``schedule`` cannot start (``InfeasibleStartError``); empty: every terminal set of ``src``
    lies in ``dst``'s Controller domain (module docstring). ``tube=True``: the vertices of each
    terminal set ⊕ ``src``'s tube Z instead (the states around a plan that ends in it; the sums
    of their vertices include the vertices of the sum). Sets of dimension <= 3."""
    if src.model.n != dst.model.n:
        raise ValueError(f"the designs have states of different dimension: {src.model.n} and {dst.model.n}")
    failures = []
    Z = src.Z.vertices() if tube else np.zeros((1, src.model.n))
    for name, T in src.terminal_sets.items():
        V = (T.vertices()[:, None, :] + Z[None, :, :]).reshape(-1, src.model.n)
        c = V.mean(axis=0)
        for v in c + (1.0 + expand) * (V - c):
            try:
                RSCAFilter(dst).reset(v, schedule)
            except InfeasibleStartError:
                failures.append((name, v))
    return failures
