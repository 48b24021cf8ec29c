"""Binding a constraint schedule to a filter: its alternatives' padded bounds, the pre-check boxes,
the terminal sets' admissibility, the (alternative, terminal) pairs in the order to try them, and
the padded preview.

``ScheduleBinding`` is a mixin of ``SafetyFilter``: the filters differ only in how they tighten
the bounds (``_tighten``: X_t ⊖ Z and X_t ⊖ D for the tube filter, X_t itself for the SCAs) and
in whether they hold bounds between samples (``_holds_between``). A refreshed traffic schedule is
bound every step, so this is on the hot path: all alternatives at once as stacked arrays
``(n_alt, T_pad, n)``, with the same elementwise operations per entry as one alternative at a
time, hence the same bits (``tests/test_fast_path.py`` checks it against a plain version).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .alternatives import BoundAlternative, TerminalSteps
from .between import BetweenSamples, between_checks
from .fast import Kernels
from .mpc import ARITHMETIC_MARGIN, SOLVER_MARGIN
from .qp import INF
from .reference_path import PATH, ReferencePath
from .schedule import ConstraintSchedule, as_alternatives

if TYPE_CHECKING:
    from .design import RSCADesign

__all__ = ["ScheduleBinding"]

Pair = tuple[int, str | None]  # (alternative index, terminal set name)


class ScheduleBinding:
    """The schedule half of a filter (see the module docstring); state lives on the filter."""

    # set by SafetyFilter.__init__
    design: RSCADesign
    N: int
    n: int
    E: np.ndarray
    terminal_names: tuple[str | None, ...]
    _boxes: dict[str, tuple[np.ndarray, np.ndarray]]
    _tile_cache: dict[int, dict[str, np.ndarray]]
    _psi_source: np.ndarray | None
    _psi: np.ndarray
    _paths: dict[str, ReferencePath]  # reference paths by alternative label (reference_path.py)
    _between: BetweenSamples | None
    _kernels: Kernels | None  # the filter's compiled checks (``fast.kernels()``), or None
    _with_terminal: bool
    _holds_between: bool = False
    _compiled_bind: bool = False  # True where ``_kernels.bind_bounds`` is this class's ``_tighten`` + margins
    schedule: ConstraintSchedule | None
    alternatives: tuple[ConstraintSchedule, ...]

    # ------------------------------------------------------------ hooks
    def _tile_boxes(self) -> dict:
        """The boxes whose bounds are tiled for ``_tighten`` (none for the plain filters)."""
        return {}

    def _tighten(self, raw_lb, raw_ub, rl, ru, tile):
        """``(tl, tu, pl, pu)``: the stage bounds (T_pad, n) per alternative and the flat pre-check
        bounds before the arithmetic margin; the plain version keeps X_t."""
        return raw_lb, raw_ub, rl.copy(), ru.copy()

    # ------------------------------------------------------------ binding
    def _tiles(self, T_pad: int) -> dict[str, np.ndarray]:
        """The bounds of ``_tile_boxes`` tiled over ``T_pad`` steps (flat ``(T_pad * n,)``), cached."""
        t = self._tile_cache.get(T_pad)
        if t is None:
            boxes = self._tile_boxes()
            t = {f"{k}_{side}": np.tile(getattr(b, side), T_pad) for k, b in boxes.items() for side in ("lb", "ub")}
            self._tile_cache[T_pad] = t
        return t

    def _terminal_names_of(self, alts) -> list[tuple[str | None, ...]]:
        """The terminal sets each alternative allows, in the design's order (checked by name)."""
        d = self.design
        out = []
        for a in alts:
            allowed = a.terminals
            if self._with_terminal and allowed is not None:
                unknown = [t for t in allowed if t not in d.terminal_sets]
                if unknown:
                    raise ValueError(f"unknown terminal set {unknown[0]!r}; the design has {sorted(d.terminal_sets)}")
            out.append(
                tuple(t for t in self.terminal_names if allowed is None or t in allowed)
                if self._with_terminal
                else (None,)
            )
        return out

    def _stacked(self, alts, T_pad: int) -> tuple[np.ndarray, np.ndarray]:
        """Raw bounds ``(n_alt, T_pad, n)``, padded (the last bounds repeat) and ±inf -> ±INF."""
        T0, n = alts[0].T, self.n
        raw_lb, raw_ub = np.empty((len(alts), T_pad, n)), np.empty((len(alts), T_pad, n))
        for i, a in enumerate(alts):
            raw_lb[i, :T0], raw_lb[i, T0:] = a.lb, a.lb[-1]
            raw_ub[i, :T0], raw_ub[i, T0:] = a.ub, a.ub[-1]
        for r in (raw_lb, raw_ub):  # what the solvers read as none
            np.minimum(r, INF, out=r)
            np.maximum(r, -INF, out=r)
        return raw_lb, raw_ub

    def _bind(self, schedule, start: int = 0, alts: tuple[ConstraintSchedule, ...] | None = None) -> None:
        """Prepare the alternatives' bounds and the admissibility of every terminal set."""
        alts = as_alternatives(schedule) if alts is None else alts
        n = self.n
        if alts[0].lb.shape[1] != n:
            raise ValueError(f"schedule has state dimension {alts[0].lb.shape[1]}, the model has n = {n}")
        names_of = self._terminal_names_of(alts)
        T_pad, n_alt = alts[0].T + self.N + 2, len(alts)
        raw_lb, raw_ub = self._stacked(alts, T_pad)
        between = self._between_bounds(alts, raw_lb, raw_ub)
        # elementwise work on flat (n_alt, T_pad * n) views with tiled vectors: the same operations
        # per entry as broadcasting an (n,) vector, several times faster for a short last axis
        tile = self._tiles(T_pad)
        rl, ru = raw_lb.reshape(n_alt, -1), raw_ub.reshape(n_alt, -1)
        chk = self._between
        if self._kernels is not None and self._compiled_bind:  # the same operations in one compiled pass
            c, room_down, room_up = (-1, 0.0, 0.0) if chk is None else (chk.c, chk.room_down, chk.room_up)
            tl, tu, pre, stage_lb, stage_ub, first = self._kernels.bind_bounds(
                rl, ru, *(tile[k] for k in ("Z_lb", "Z_ub", "D_lb", "D_ub")), ARITHMETIC_MARGIN, SOLVER_MARGIN, INF,
                c, room_down, room_up, start, n,
            )  # fmt: skip
            has_blocked, first_blocked = first >= 0, first
        else:
            tl, tu, pl, pu = self._tighten(raw_lb, raw_ub, rl, ru, tile)
            pu -= ARITHMETIC_MARGIN
            pl += ARITHMETIC_MARGIN
            if between is not None:  # room for the plans' motion between samples (between.py)
                self._make_room(tl, tu)
            # the pre-check boxes [lb; ub] per step, (T_pad, n_alt, 2, n): one step's block is contiguous
            pre = np.empty((T_pad, n_alt, 2, n))
            pre[:, :, 0] = pl.reshape(n_alt, T_pad, n).transpose(1, 0, 2)
            pre[:, :, 1] = pu.reshape(n_alt, T_pad, n).transpose(1, 0, 2)
            # the first step (from ``start``) whose stage box is empty, per alternative
            crossed = (tl[:, start:] > tu[:, start:]).reshape(n_alt, -1)  # (n_alt, (T_pad - start) n)
            has_blocked = crossed.any(axis=1)
            first_blocked = crossed.argmax(axis=1) // n + start
            stage_lb = np.minimum(tl + SOLVER_MARGIN, INF)
            stage_ub = np.maximum(tu - SOLVER_MARGIN, -INF)
        prepared = [
            BoundAlternative(
                label=a.label,
                terminals=names_of[i],
                raw_lb=raw_lb[i],
                raw_ub=raw_ub[i],
                stage_lb=stage_lb[i],
                stage_ub=stage_ub[i],
                tight_lb=tl[i],
                tight_ub=tu[i],
                t_min=TerminalSteps(names_of[i], tl[i], tu[i], self._boxes, tile),
                empty_at=int(first_blocked[i]) if has_blocked[i] else None,
                between_lb=None if between is None else between[0][i],
                between_ub=None if between is None else between[1][i],
            )
            for i, a in enumerate(alts)
        ]
        self._alts = prepared
        self._by_label = {a.label: i for i, a in enumerate(prepared)}
        self._pre_all = pre
        self._n_alt = n_alt
        self._bind_preview(alts[0].psi)
        self._attach_paths()
        self._T = T_pad
        self._source = schedule
        self.alternatives = alts
        self.schedule = alts[0]

    def _attach_paths(self) -> None:
        """Attach each alternative's reference path (planned at reset for this preview, kept by
        label: a refreshed alternative only grows) as the terminal ``PATH``, admissible at every
        step; a path planned with another preview is dropped. Then every live (alternative,
        terminal) pair in the default order: fixed terminal sets first, the path last."""
        paths = self._paths
        for label in [lb for lb, p in paths.items() if p.psi is not self._psi]:
            del paths[label]
        for a in self._alts:
            if a.label in paths and a.empty_at is None:
                a.terminals = (*a.terminals, PATH) if PATH not in a.terminals else a.terminals
                a.t_min.attach(PATH, 0)
        self._pairs = [(i, t) for i, a in enumerate(self._alts) if a.empty_at is None for t in a.terminals]
        self._combo_cache: dict = {}

    def _bind_preview(self, psi: np.ndarray) -> None:
        """The padded preview (a straight road after the end) and its effect ``E psi`` on x̂; a
        refreshed schedule usually keeps the preview: the padded one is reused if the values are
        equal (compared with our own copy, so an array edited in place is never stale)."""
        last = self._psi_source
        if last is None or psi.shape != last.shape or not np.array_equal(psi, last):
            self._psi = np.vstack([psi, np.zeros((self.N + 2, psi.shape[1]))])
            self._psi.setflags(write=False)  # plans keep views of it (never edited, only replaced)
            self._Epsi = self._psi @ self.E.T  # (T_pad, n)
            self._psi_source = psi.copy()

    # ------------------------------------------------------------ between samples
    def _between_bounds(self, alts, raw_lb: np.ndarray, raw_ub: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Continuous time (``between.py``): the interval bounds ``I_t`` (..., T_pad) of the schedule's
        ``between`` component, whose rows bound it over ``[t, t + ts]``; the raw bounds of that
        component become the sample bounds ``I_{t-1} ∩ I_t`` (in place). ``None``: sampled only."""
        between = alts[0].between if self._holds_between else ()
        if not between:
            self._between = None
            return None
        if len(between) != 1:
            raise ValueError(f"between-sample bounds are supported on one state component, got {between}")
        c = between[0]
        # memoised per design content; on the path the filter was built for (compiled or numpy)
        self._between = between_checks(self.design, c, self._kernels)
        ilb, iub = raw_lb[..., c].copy(), raw_ub[..., c].copy()
        np.maximum(ilb[..., :-1], ilb[..., 1:], out=raw_lb[..., 1:, c])
        np.minimum(iub[..., :-1], iub[..., 1:], out=raw_ub[..., 1:, c])
        return ilb, iub

    def _make_room(self, tl: np.ndarray, tu: np.ndarray) -> None:
        """Move the stage bounds (X_t ⊖ Z) of the between component in by the plans' room (in place)."""
        chk = self._between
        assert chk is not None
        c: int = chk.c
        tl[..., c] += chk.room_down
        tu[..., c] -= chk.room_up

    # ------------------------------------------------------------ pairs
    def _pair(self, labelled: tuple[str, str | None] | None) -> Pair | None:
        """The live (alternative index, terminal) pair of a (label, terminal) pair, if any."""
        if labelled is None:
            return None
        i = self._by_label.get(labelled[0])
        if i is None or self._alts[i].empty_at is not None or labelled[1] not in self._alts[i].t_min:
            return None
        return (i, labelled[1])

    def _combos(self, first: tuple[str, str | None] | None, only: tuple | None = None):
        """(alternative index, terminal) pairs in the order to try: ``first`` (if still known),
        then every other live pair (or only those in ``only``); dead alternatives are skipped.
        Cached per bound schedule (a tuple, never edited)."""
        key = (first, only)
        got = self._combo_cache.get(key)
        if got is not None:
            return got
        head: list[Pair] = []
        for c in (first, *(only or ())):
            pair = self._pair(c)
            if pair is not None and pair not in head:
                head.append(pair)
        got = tuple(head) if only is not None else tuple(head + [c for c in self._pairs if c not in head])
        self._combo_cache[key] = got
        return got

    def preview(self, k: int) -> np.ndarray:
        """psi_k (p,): the preview of step k in the bound schedule (what x̂_{k+1} was predicted with)."""
        if self.schedule is None:
            raise RuntimeError("call reset(x0, schedule) first")
        return self._psi[k]

    def admissible_from(self, corridor: str, terminal: str | None) -> float:
        """The first plan-end step at which ``terminal`` is admissible in the alternative labelled
        ``corridor`` of the bound schedule (``inf``: never; 0 for the SCA, which has no terminal set)."""
        i = self._by_label.get(corridor)
        if i is None:
            raise KeyError(f"no alternative labelled {corridor!r}; the schedule has {sorted(self._by_label)}")
        return self._alts[i].t_min[terminal]
