"""A bound schedule's alternatives as the filters use them: padded bound arrays per alternative and,
per terminal set, the first plan-end step at which it is admissible (computed on first use)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ADMISSIBLE_TOL", "BoundAlternative", "TerminalSteps"]

ADMISSIBLE_TOL = 1e-12  # LP rounding of a terminal set's bounding box (sets touch X ⊖ Z by construction)


@dataclass
class BoundAlternative:
    """One alternative of the bound schedule: its bounds prepared for the problems (padded arrays).

    ``stage_lb/ub``: the stage constraints as posed (X_t ⊖ Z for the tube, X_t for the SCA, moved
    ``SOLVER_MARGIN`` inwards); ``tight_lb/ub``: the same unshrunk (what a candidate is verified
    against); ``raw_lb/ub``: X_t; ``t_min[name]``: first plan-end step at which the terminal set is
    admissible (``inf``: never); ``empty_at``: first step whose stage box is empty (or None);
    ``between_lb/ub`` (T_pad,): the interval bounds of the schedule's ``between`` component over
    each step ``[t, t + ts]`` (``None``: sampled semantics, ``between.py``).
    """

    label: str
    terminals: tuple[str | None, ...]
    raw_lb: np.ndarray
    raw_ub: np.ndarray
    stage_lb: np.ndarray
    stage_ub: np.ndarray
    tight_lb: np.ndarray
    tight_ub: np.ndarray
    t_min: TerminalSteps
    empty_at: int | None
    between_lb: np.ndarray | None = None
    between_ub: np.ndarray | None = None


class TerminalSteps:
    """``t_min[name]`` of one alternative: the first plan-end step at which terminal set ``name``
    is admissible (``X_N ⊆ X_τ ⊖ Z`` for every τ >= t; ``inf``: never), computed on first use.

    ``tl``, ``tu`` (T_pad, n): the alternative's X_t ⊖ Z; ``tiles``: the filter's per-length cache
    of terminal bounding boxes tiled over T_pad steps. t_min is one past the last step at which
    the terminal set's bounding box is not inside the stage box (up to the LP rounding
    tolerance). A refreshed traffic schedule is bound every step, and only the pairs actually
    tried are needed, so nothing is computed before it is asked for.
    """

    __slots__ = ("_boxes", "_cache", "_loose", "_names", "_tiles", "_tl", "_tu")

    def __init__(self, names: tuple, tl: np.ndarray, tu: np.ndarray, boxes: dict, tiles: dict) -> None:
        self._names, self._tl, self._tu, self._boxes, self._tiles = names, tl, tu, boxes, tiles
        self._cache: dict = {}
        self._loose: tuple[np.ndarray, np.ndarray] | None = None

    def __contains__(self, name) -> bool:
        return name in self._names

    def __iter__(self):
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __getitem__(self, name) -> float:
        t = self._cache.get(name)
        if t is not None:
            return t
        if name not in self._names:
            raise KeyError(name)
        if name is None:  # no terminal set (the SCA): every plan end is allowed
            t = 0
        else:
            if self._loose is None:  # X_t ⊖ Z loosened by the tolerance, flat (T_pad * n,)
                self._loose = ((self._tl - ADMISSIBLE_TOL).reshape(-1), (self._tu + ADMISSIBLE_TOL).reshape(-1))
            lo, hi = self._loose
            key = ("terminal", name)
            tiled = self._tiles.get(key)
            if tiled is None:
                T_pad = self._tl.shape[0]
                tiled = self._tiles[key] = tuple(np.tile(b, T_pad) for b in self._boxes[name])
            # not (box lb >= stage lb and box ub <= stage ub) at some coordinate: flat indices
            bad_lo = np.flatnonzero(tiled[0] < lo)
            bad_hi = np.flatnonzero(tiled[1] > hi)
            last = max(bad_lo[-1] if bad_lo.size else -1, bad_hi[-1] if bad_hi.size else -1)
            if last < 0:
                t = 0
            else:
                step = int(last) // self._tl.shape[1]
                t = math.inf if step == self._tl.shape[0] - 1 else step + 1
        self._cache[name] = t
        return t

    def attach(self, name: str, t: float) -> None:
        """Add terminal ``name`` admissible from step ``t`` (a reference path: ``reference_path.py``)."""
        if name not in self._names:
            self._names = (*self._names, name)
        self._cache[name] = t

    def values(self):
        return [self[name] for name in self._names]
