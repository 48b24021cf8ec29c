"""Per-episode constraint data of the filters: the boxes X_t, the preview psi_t, the terminal sets allowed.

A ``ConstraintSchedule`` is one convex corridor in time: X_t is a box per step. Obstacles make the
free road non-convex (each can be passed on either side), so an episode may come as several
*alternatives*, one schedule per way of passing the obstacles (a side assignment), all sharing
the same preview; the filters plan in whichever alternative admits a verified plan (see
``rsca.py``). ``label`` names an alternative so that a refreshed family (moving obstacles
predicted again) can be matched to the one a stored plan used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["ConstraintSchedule", "InfeasibleStartError", "as_alternatives"]


class InfeasibleStartError(ValueError):
    """The episode admits no verified safe continuation from its initial state (refused at reset).

    ``blocked_steps``: ``{alternative label: first step at which no reference path exists for the
    tube}`` where that is the reason (``reference_path.py``), else empty."""

    def __init__(self, *args: object, blocked_steps: dict | None = None) -> None:
        super().__init__(*args)
        self._blocked: dict = dict(blocked_steps or {})  # values: steps, or () -> step (computed once, on use)

    @property
    def blocked_steps(self) -> dict[str, int]:
        self._blocked = {k: (v() if callable(v) else v) for k, v in self._blocked.items()}
        return self._blocked


class LazyText:
    """A message computed on first ``str()``: a refusal that is only counted (the wrapper's
    redraws, an evaluation's row) never pays for the bisection that names its blocked step.
    Pickles as the text itself."""

    __slots__ = ("_fn", "_text")

    def __init__(self, fn) -> None:
        self._fn = fn
        self._text: str | None = None

    def __str__(self) -> str:
        if self._text is None:
            self._text = str(self._fn())
        return self._text

    __repr__ = __str__

    def __reduce__(self):
        return (str, (str(self),))


@dataclass
class ConstraintSchedule:
    """Per-episode data over steps ``t = 0..T-1`` (SI units).

    ``lb``, ``ub`` (T, n): the state box X_t; ``psi`` (T, p): the road's psi_dot_des (rad/s);
    ``terminal``: the terminal sets a plan may end in: one name, a tuple of names, or ``None``
    for every terminal set of the design (each is used only where it is admissible: see
    ``rsca.py``). ``label``: the alternative's name (e.g. the side each obstacle is passed on).
    ``between``: the state components whose bounds must hold *between* samples too (continuous
    time, ``intersample.py``): over ``[t, t + ts]`` component c stays in
    ``[max(lb[t, c], lb[t+1, c]), min(ub[t, c], ub[t+1, c])]``; ``()`` (default) constrains the
    sampling instants only (the paper's semantics).
    Steps past T repeat the last bounds with zero preview (a straight road after the end).
    """

    lb: np.ndarray
    ub: np.ndarray
    psi: np.ndarray
    terminal: str | tuple[str, ...] | None = None
    label: str = ""
    between: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        self.lb = np.atleast_2d(np.asarray(self.lb, dtype=float))
        self.ub = np.atleast_2d(np.asarray(self.ub, dtype=float))
        self.psi = np.asarray(self.psi, dtype=float)
        if self.psi.ndim == 1:
            self.psi = self.psi[:, None]
        if self.lb.shape != self.ub.shape or self.lb.shape[0] != self.psi.shape[0]:
            raise ValueError(f"schedule shapes differ: lb {self.lb.shape}, ub {self.ub.shape}, psi {self.psi.shape}")
        # one reduction each (NaN propagates through the sum; ±inf bounds are allowed)
        if math.isnan(self.lb.sum() - self.ub.sum()) and (np.isnan(self.lb).any() or np.isnan(self.ub).any()):
            raise ValueError("schedule contains NaN bounds or a non-finite preview")
        if not math.isfinite(self.psi.sum()) and not np.isfinite(self.psi).all():
            raise ValueError("schedule contains NaN bounds or a non-finite preview")
        if self.terminal is not None and not isinstance(self.terminal, str):
            self.terminal = tuple(self.terminal)
            if not self.terminal or not all(isinstance(t, str) for t in self.terminal):
                raise ValueError(f"terminal must be a name, a non-empty tuple of names or None, got {self.terminal!r}")
        self.between = tuple(int(c) for c in self.between)
        if any(not 0 <= c < self.lb.shape[1] for c in self.between):
            raise ValueError(f"between must name state components in [0, {self.lb.shape[1]}), got {self.between!r}")

    @property
    def T(self) -> int:
        return self.lb.shape[0]

    @property
    def terminals(self) -> tuple[str, ...] | None:
        """The allowed terminal set names as a tuple (``None``: all of the design's)."""
        if self.terminal is None or isinstance(self.terminal, tuple):
            return self.terminal
        return (self.terminal,)

    def padded(self, extra: int) -> ConstraintSchedule:
        """The schedule extended by ``extra`` steps (last bounds, zero preview)."""
        return ConstraintSchedule(
            np.vstack([self.lb, np.repeat(self.lb[-1:], extra, axis=0)]),
            np.vstack([self.ub, np.repeat(self.ub[-1:], extra, axis=0)]),
            np.vstack([self.psi, np.zeros((extra, self.psi.shape[1]))]),
            self.terminal,
            self.label,
            self.between,
        )


def as_alternatives(schedule: ConstraintSchedule | Sequence[ConstraintSchedule]) -> tuple[ConstraintSchedule, ...]:
    """One schedule or a family of alternatives, checked: same length, state dimension and preview."""
    if isinstance(schedule, ConstraintSchedule):
        return (schedule,)
    try:
        alts = tuple(schedule)
    except TypeError:
        raise TypeError(
            f"constraints must be a ConstraintSchedule or a sequence of them, got {type(schedule).__name__}"
        ) from None
    if not alts:
        raise ValueError("an empty family of constraint schedules (no way to pass the obstacles)")
    for a in alts:
        if not isinstance(a, ConstraintSchedule):
            raise TypeError(f"constraints must be ConstraintSchedules, got a {type(a).__name__}")
    first = alts[0]
    for a in alts[1:]:
        if a.lb.shape != first.lb.shape or not np.array_equal(a.psi, first.psi) or a.between != first.between:
            raise ValueError(
                "the alternatives of one episode must share their length, state dimension, preview and between"
            )
    labels = [a.label for a in alts]
    if len(set(labels)) != len(labels):
        raise ValueError(f"the alternatives need distinct labels, got {labels}")
    return alts
