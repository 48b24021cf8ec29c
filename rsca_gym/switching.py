"""Switching between two designs in Controller mode: where it is certain to succeed.

A filter of design B reset at the current state ``x`` (``SafetyFilter.reset``) starts B's
Controller from a verified plan, which restarts the Theorem's candidate there: the sound band
switch of highway-v0's speed ladder (``HighwayEnvAdapter.propose_episode``). The reset succeeds
exactly where B's Controller QP has a verified plan from ``x``. That set is convex: plans are
linear in ``x`` and the constraints they meet are linear, so a convex combination of plans from
two states is a plan from their combination meeting the same (shrunk) bounds. Hence if the reset
succeeds at every vertex of a convex set S, it succeeds everywhere in S.

``domain_radii`` measures the domain itself: along rays from a point inside, by bisection on the
reset's success. A domain whose radius is at least another's along every ray contains it there
(both are convex, so star-shaped from the point); a measurement, not a proof: it samples the
directions.

``steps_into_terminal_set`` bounds the wait the other way round: a plan that ends in a terminal set
T = Omega ⊕ x_sr leaves the state in T ⊕ Z, and under the terminal law ``q+ = A_K q + w`` (q = x -
x_sr, w in ``design.terminal_disturbance(name)``, as ``verify_design`` checks it) the state is in T
itself after j steps for every disturbance once ``A_K^j (Omega ⊕ Z) ⊕ sum_{i<j} A_K^i W ⊆ Omega``
(support functions, row by row); T is robustly invariant, so it stays there.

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

__all__ = ["domain_radii", "starts", "steps_into_terminal_set", "switch_failures"]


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
            if not starts(dst, schedule, v):
                failures.append((name, v))
    return failures


def starts(design: RSCADesign, schedule: ConstraintSchedule, x: np.ndarray) -> bool:
    """Whether a filter of ``design`` under ``schedule`` can start at ``x`` (a verified Controller plan)."""
    try:
        RSCAFilter(design).reset(x, schedule)
        return True
    except InfeasibleStartError:
        return False


def domain_radii(
    design: RSCADesign,
    schedule: ConstraintSchedule,
    origin: np.ndarray,
    directions: np.ndarray,
    iters: int = 40,
    r_max: float = 2.0,
) -> np.ndarray:
    """``(R,)``: for each of ``directions (R, n)``, the largest r in [0, r_max] (to ``r_max 2^-iters``)
    with ``origin + r d`` in the Controller domain of ``design`` under ``schedule`` (module docstring);
    ``ValueError`` if ``origin`` is not in it."""
    origin = np.asarray(origin, dtype=float)
    if not starts(design, schedule, origin):
        raise ValueError(f"the origin {origin} is not in the Controller domain")
    out = []
    for d in np.atleast_2d(np.asarray(directions, dtype=float)):
        lo, hi = 0.0, float(r_max)
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if starts(design, schedule, origin + mid * d) else (lo, mid)
        out.append(lo)
    return np.array(out)


def steps_into_terminal_set(design: RSCADesign, name: str, max_steps: int = 500, margin: float = 1e-6) -> int | None:
    """The least j <= ``max_steps`` after which the terminal law brings every state of terminal set
    ``name`` ⊕ the tube Z into the terminal set itself, whatever the disturbance (module docstring);
    ``None`` if none. Each row must hold with ``margin`` to spare (above the LP solver's 1e-7
    tolerance on the support values)."""
    Omega = design.terminal_sets[name].translate(-design.safe_references[name])
    A_K, W = design.A_K, design.terminal_disturbance(name)
    H, h = Omega.H, Omega.h
    C = H.copy()  # rows of H A_K^j, as directions
    spread = np.zeros(len(h))  # sum_{i<j} h_W(A_K^i^T H_r)
    for j in range(max_steps + 1):
        if np.all(Omega.support(C) + design.Z.support(C) + spread <= h - margin):
            return j
        spread += W.support(C)
        C = C @ A_K
    return None
