"""Solver seam for the MPC QPs: ``min 0.5 z'Hz + f'z  s.t.  lower <= G z <= upper``.

The first ``n_bounded`` variables may also carry simple bounds. ``H`` and ``G`` are fixed at
``setup``; each ``solve`` passes new vectors only. Backends:

- ``DAQPBackend`` (dual active-set, dense, warm-started from the previous working set);
- ``PIQPBackend`` (proximal interior point, the design's named solver).

Every return code is checked. Crossed bounds (some lower > upper) are reported as
``"infeasible"``: DAQP's ``update`` rejects them (flag < 0) and keeps the previous data, so a
``solve`` after it would return the old feasible answer; the backend never calls ``solve`` then
and rebuilds its workspace on the next call.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol

import daqp
import numpy as np
import piqp

__all__ = ["BACKENDS", "INF", "DAQPBackend", "PIQPBackend", "QPBackend", "QPResult", "make_backend"]

INF = 1e30  # what the backends read as infinity


@dataclass
class QPResult:
    """``status``: "optimal" | "infeasible" | "error:<detail>"; ``z`` only when optimal."""

    status: str
    z: np.ndarray | None
    solve_time_s: float


class QPBackend(Protocol):
    """``setup(H, G, n_bounded)`` once; ``solve(f, lower, upper)`` per step.

    ``lower``/``upper`` have ``n_bounded + G.shape[0]`` entries: first the simple bounds of the
    first ``n_bounded`` variables, then the rows of ``G`` (DAQP's layout). ``±INF`` means none.
    """

    name: str

    def setup(self, H: np.ndarray, G: np.ndarray, n_bounded: int) -> None: ...

    def solve(self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QPResult: ...


class DAQPBackend:
    """DAQP through its reusable ``Model`` (no allocation per solve, warm-started)."""

    name = "daqp"

    def __init__(self, primal_tol: float = 1e-10) -> None:
        self.primal_tol = primal_tol
        self._model: Any = None  # daqp.Model once set up

    def setup(self, H: np.ndarray, G: np.ndarray, n_bounded: int) -> None:
        self._H = np.ascontiguousarray(H, dtype=float)
        self._G = np.ascontiguousarray(G, dtype=float)
        m = n_bounded + G.shape[0]
        self._sense = np.zeros(m, dtype=np.int32)
        self._model = None

    def __getstate__(self) -> dict:
        # DAQP's workspace cannot be copied or pickled: a copy rebuilds it on its first solve
        return {**self.__dict__, "_model": None}

    def _new_model(self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> int:
        self._model = daqp.Model()
        flag, _ = self._model.setup(self._H, f, self._G, upper, lower, self._sense.copy())
        self._model.settings = {"primal_tol": self.primal_tol}
        return flag

    def solve(self, f, lower, upper) -> QPResult:
        t0 = time.perf_counter()
        if self._model is None:
            flag = self._new_model(f, lower, upper)
        else:
            flag = self._model.update(f=f, bupper=upper, blower=lower)
        if flag < 0:
            # DAQP rejects crossed bounds and keeps its old data: never solve on it
            self._model = None
            status = "infeasible" if bool(np.any(lower > upper)) else f"error:daqp setup/update flag {flag}"
            return QPResult(status, None, time.perf_counter() - t0)
        x, _, exitflag, _ = self._model.solve()
        dt = time.perf_counter() - t0
        if exitflag == 1:
            return QPResult("optimal", x, dt)
        self._model = None  # start the next solve from a clean workspace
        if exitflag == -1:
            return QPResult("infeasible", None, dt)
        return QPResult(f"error:daqp exit flag {exitflag}", None, dt)


class PIQPBackend:
    """PIQP's dense solver; rows as ``h_l <= G z <= h_u``, simple bounds as ``x_l <= z <= x_u``."""

    name = "piqp"

    def __init__(self, eps_abs: float = 1e-9, eps_rel: float = 1e-10) -> None:
        self.eps_abs, self.eps_rel = eps_abs, eps_rel

    def setup(self, H: np.ndarray, G: np.ndarray, n_bounded: int) -> None:
        self._H = np.asfortranarray(H, dtype=float)
        self._G = np.asfortranarray(G, dtype=float)
        self._nb = n_bounded
        self._nz = H.shape[0]
        self._xl = np.full(self._nz, -np.inf)
        self._xu = np.full(self._nz, np.inf)
        self._solver: Any = None  # piqp.DenseSolver once set up

    def __getstate__(self) -> dict:
        # PIQP's workspace cannot be copied or pickled: a copy rebuilds it on its first solve
        return {**self.__dict__, "_solver": None}

    def solve(self, f, lower, upper) -> QPResult:
        t0 = time.perf_counter()
        if bool(np.any(lower > upper)):
            return QPResult("infeasible", None, time.perf_counter() - t0)
        nb = self._nb
        self._xl[:nb] = lower[:nb]
        self._xu[:nb] = upper[:nb]
        hl = np.where(lower[nb:] <= -INF, -np.inf, lower[nb:])
        hu = np.where(upper[nb:] >= INF, np.inf, upper[nb:])
        f = np.asarray(f, dtype=float)
        if self._solver is None:
            s = piqp.DenseSolver()
            s.settings.eps_abs = self.eps_abs
            s.settings.eps_rel = self.eps_rel
            s.settings.verbose = False
            s.setup(self._H, f, None, None, self._G, hl, hu, self._xl, self._xu)
            self._solver = s
        else:
            self._solver.update(c=f, h_l=hl, h_u=hu, x_l=self._xl, x_u=self._xu)
        status = self._solver.solve()
        dt = time.perf_counter() - t0
        if status == piqp.PIQP_SOLVED:
            return QPResult("optimal", np.array(self._solver.result.x), dt)
        self._solver = None
        if status == piqp.PIQP_PRIMAL_INFEASIBLE:
            return QPResult("infeasible", None, dt)
        return QPResult(f"error:piqp {status}", None, dt)


BACKENDS = {"daqp": DAQPBackend, "piqp": PIQPBackend}


def make_backend(name: str) -> QPBackend:
    """A fresh backend by name ("daqp" or "piqp")."""
    try:
        return BACKENDS[name]()
    except KeyError:
        raise ValueError(f"unknown QP solver {name!r}; choose one of {sorted(BACKENDS)}") from None
