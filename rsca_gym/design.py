"""The offline RSCA design: K, P, the tube Z, tightened constraints and terminal sets.

``design_tube_mpc`` works for any linear model with box state/input constraints and named
terminal references; ``design_rsca`` fills it with the lane-keeping data of the paper (Sec. V-VI)
and caches the result on disk, keyed by every input.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from . import __version__, design_cache
from .constraints import LaneConstraints
from .design_cache import cache_dir
from .model import LinearModel
from .sets import Box, EmptySetError, HPolytope, Zonotope, check_rpi
from .tube import TubeSet, closed_loop, lqr_gain, terminal_set, tube_set

__all__ = [
    "DesignEnvelopeError",
    "DesignVerificationError",
    "RSCADesign",
    "cache_dir",
    "design_rsca",
    "design_tube_mpc",
    "ensure_verified",
    "verify_design",
]

DEFAULT_CURVATURE_BOUND = 1.0 / 500.0  # 1/m
EDGE_TERMINALS = ("upper", "lower")  # the paper's safe references, next to the road edges
# bands of width epsilon around these e_y (m); measured on 300 multi-obstacle layouts (seed 0), the
# share refused at reset: 20.0 % with the edge bands only, 4.7 % + "centre", 1.7 % + the ±2 m
# bands (3.3 % with ±4 m instead; 0 % of 300 traffic scenarios in every case)
BAND_TERMINALS = {"centre": 0.0, "upper-2m": 2.0, "lower-2m": -2.0}
DEFAULT_TERMINAL_FAMILY = ("upper", "lower", "centre", "upper-2m", "lower-2m")


class DesignEnvelopeError(EmptySetError):
    """No terminal set exists for the requested (speed, disturbance, curvature) combination."""


class DesignVerificationError(ValueError):
    """A design fails one of the set conditions its guarantees rest on (``verify_design``)."""


class _FrozenDict(dict):
    """A dict that refuses changes (designs are shared between filters and processes)."""

    def _refuse(self, *args, **kwargs):
        raise TypeError("a design's sets are read-only")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = _refuse  # type: ignore[assignment]

    def __reduce__(self):
        return (_FrozenDict, (dict(self),))


def _read_only(a: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return None
    a = np.array(a, dtype=float)  # an owned copy
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class RSCADesign:
    """Everything the Supervisor and Controller tube MPCs need (arrays in SI units).

    Shapes for state dimension n, input dimension m: ``K (m, n)``, ``P, Q (n, n)``, ``R (m, m)``.
    ``X``, ``U`` are the nominal (untightened) box constraints; ``X_tight = X ⊖ Z``,
    ``U_controller = U ⊖ K Z`` (Controller TMPC), ``U_supervisor = (U ⊖ K Z) ⊖ K D``
    (Supervisor TMPC), ``X_minus_D = X ⊖ D`` (pre-check). ``Z_box`` is Z's bounding box, used to
    tighten time-varying box constraints: ``X_t ⊖ Z = [lb_t - Z_box.lb, ub_t - Z_box.ub]``.
    ``terminal_sets[name]`` are in the original coordinates x; ``safe_references[name]`` is x_sr.
    ``psi_bound`` is the interval Psi (rad/s) the terminal sets are robust to. ``F (m, p)``, if
    set, is the curvature feedforward of the terminal law ``u = K (x - x_sr) + F psi`` (``None``:
    the paper's ``u = K (x - x_sr)``).
    """

    model: LinearModel
    K: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    horizon: int
    D: Box
    Z: HPolytope
    X: Box
    U: Box
    terminal_sets: dict[str, HPolytope]
    safe_references: dict[str, np.ndarray]
    psi_bound: tuple[float, float]
    diagnostics: dict = field(default_factory=dict)
    F: np.ndarray | None = None  # curvature feedforward of the terminal law u = K (x - x_sr) + F psi

    def __post_init__(self) -> None:
        # a design is shared (filters, adapters, the in-process memo): nothing in it may change
        for name in ("K", "P", "Q", "R", "F"):
            object.__setattr__(self, name, _read_only(getattr(self, name)))
        object.__setattr__(self, "terminal_sets", _FrozenDict(self.terminal_sets))
        object.__setattr__(
            self, "safe_references", _FrozenDict({k: _read_only(v) for k, v in self.safe_references.items()})
        )
        object.__setattr__(self, "psi_bound", (float(self.psi_bound[0]), float(self.psi_bound[1])))

    @cached_property
    def fingerprint(self) -> str:
        """SHA-256 (32 hex digits) of everything the filters use: model, gains, weights, horizon,
        D, Z, X, U, terminal sets and safe references, Psi and F (not the diagnostics).

        Two designs with equal fingerprints certify identically; the wrapper keys its filters by it.
        """
        h = hashlib.sha256()
        for name, a in self._arrays().items():
            h.update(name.encode())
            h.update(repr(a.shape).encode())
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
        h.update(repr((self.model.ts, self.model.vx, self.horizon, self.psi_bound, list(self.terminal_sets))).encode())
        return h.hexdigest()[:32]

    def _arrays(self) -> dict[str, np.ndarray]:
        arrays = {
            "A": self.model.A,
            "B": self.model.B,
            "E": self.model.E,
            "K": self.K,
            "P": self.P,
            "Q": self.Q,
            "R": self.R,
            "D_lb": self.D.lb,
            "D_ub": self.D.ub,
            "Z_H": self.Z.H,
            "Z_h": self.Z.h,
            "X_lb": self.X.lb,
            "X_ub": self.X.ub,
            "U_lb": self.U.lb,
            "U_ub": self.U.ub,
        }
        if self.F is not None:
            arrays["F"] = self.F
        for name, T in self.terminal_sets.items():
            arrays[f"T_{name}_H"], arrays[f"T_{name}_h"] = T.H, T.h
            arrays[f"xsr_{name}"] = self.safe_references[name]
        return arrays

    # ----------------------------------------------------------- derived sets
    @property
    def A_K(self) -> np.ndarray:
        return self.model.A + self.model.B @ self.K

    def terminal_disturbance(self, name: str) -> Zonotope:
        """``d~ = D ⊕ (E + B F) Psi ⊕ (A - I) x_sr``: what ``q = x - x_sr`` meets per step under the
        terminal law of terminal set ``name`` (``q+ = A_K q + d~``; ``verify_design``)."""
        m = self.model
        lo, hi = self.psi_bound
        E_eff = m.E if self.F is None else m.E + m.B @ self.F
        psi = Zonotope(E_eff @ np.full(m.p, 0.5 * (lo + hi)), E_eff * (0.5 * (hi - lo)))
        return Zonotope.from_box(self.D).minkowski_sum(psi).translate((m.A - np.eye(m.n)) @ self.safe_references[name])

    @cached_property
    def Z_box(self) -> Box:
        lb, ub = self.Z.bounding_box()
        return Box(lb, ub)

    @cached_property
    def X_tight(self) -> Box:
        return self.X.pontryagin_difference(self.Z)

    @cached_property
    def U_controller(self) -> Box:
        return self.U.pontryagin_difference(_kz(self))

    @cached_property
    def U_supervisor(self) -> Box:
        return self.U_controller.pontryagin_difference(Zonotope.from_box(self.D).linear_map(self.K))

    @cached_property
    def X_minus_D(self) -> Box:
        return self.X.pontryagin_difference(self.D)

    def summary(self) -> str:
        """Human-readable description (degrees only here, in user-facing text)."""
        zb = self.Z_box
        lines = [
            f"RSCA design: vx = {self.model.vx} m/s, ts = {self.model.ts} s, N = {self.horizon}",
            f"  disturbance box D: lb = {np.array2string(self.D.lb, precision=6)}, ub = {np.array2string(self.D.ub, precision=6)}",
            f"  K = {np.array2string(self.K, precision=4)}",
            f"  tube Z: {self.Z.n_constraints} rows, half-widths {np.array2string(0.5 * (zb.ub - zb.lb), precision=5)}"
            f" (support excess over the mRPI set: {100 * self.diagnostics.get('support_excess', float('nan')):.1f}%)",
            f"  tightened state box X ⊖ Z: lb = {np.array2string(self.X_tight.lb, precision=4)}, ub = {np.array2string(self.X_tight.ub, precision=4)}",
            f"  Controller inputs U ⊖ KZ: ±{math.degrees(self.U_controller.ub[0]):.3f} deg;"
            f" Supervisor inputs (U ⊖ KZ) ⊖ KD: ±{math.degrees(self.U_supervisor.ub[0]):.3f} deg",
            f"  curvature robustness: psi_dot_des in [{self.psi_bound[0]:.4f}, {self.psi_bound[1]:.4f}] rad/s",
        ]
        for name, T in self.terminal_sets.items():
            lb, ub = T.bounding_box()
            lines.append(f"  terminal set '{name}': {T.n_constraints} rows, e_y in [{lb[0]:.3f}, {ub[0]:.3f}] m")
        return "\n".join(lines)

    # ---------------------------------------------------------- persistence
    def to_bytes(self, extra_meta: dict | None = None) -> bytes:
        """An ``.npz`` image of the design (no pickles); ``extra_meta`` is stored beside it."""
        meta = {
            "ts": self.model.ts,
            "vx": self.model.vx,
            "horizon": self.horizon,
            "psi_bound": list(self.psi_bound),
            "terminal_names": list(self.terminal_sets),
            "diagnostics": self.diagnostics,
            "fingerprint": self.fingerprint,
            **(extra_meta or {}),
        }
        buf = io.BytesIO()
        arrays: dict[str, Any] = {"meta": np.array(json.dumps(meta)), **self._arrays()}
        np.savez(buf, **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> RSCADesign:
        """The design of ``to_bytes`` (raises on damaged data or a content checksum mismatch)."""
        return _decode(data)[0]


def _decode(data: bytes) -> tuple[RSCADesign, dict]:
    """``(design, meta)`` from ``RSCADesign.to_bytes``; raises on any damage."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        meta = json.loads(str(z["meta"][()]))
        if not isinstance(meta, dict):
            raise ValueError(f"meta is a {type(meta).__name__}, not a dict")
        model = LinearModel(z["A"], z["B"], z["E"], ts=float(meta["ts"]), vx=meta["vx"])
        names = meta["terminal_names"]
        design = RSCADesign(
            model=model,
            K=z["K"],
            P=z["P"],
            Q=z["Q"],
            R=z["R"],
            horizon=int(meta["horizon"]),
            D=Box(z["D_lb"], z["D_ub"]),
            Z=HPolytope(z["Z_H"], z["Z_h"], normalize=False),
            X=Box(z["X_lb"], z["X_ub"]),
            U=Box(z["U_lb"], z["U_ub"]),
            terminal_sets={n: HPolytope(z[f"T_{n}_H"], z[f"T_{n}_h"], normalize=False) for n in names},
            safe_references={n: np.array(z[f"xsr_{n}"]) for n in names},
            psi_bound=tuple(meta["psi_bound"]),
            diagnostics=dict(meta["diagnostics"]),
            F=np.array(z["F"]) if "F" in z.files else None,
        )
    if meta.get("fingerprint") != design.fingerprint:
        raise ValueError("its content does not match its checksum")
    return design, meta


def verify_design(design: RSCADesign, tol: float = 1e-12) -> dict[str, float]:
    """Re-certify by LPs the set conditions the guarantees rest on; returns the margins (<= tol).

    ``tol`` absorbs the rounding of the LP support values (terminal sets touch X ⊖ Z by
    construction); the filters verify every plan ``ARITHMETIC_MARGIN`` (1e-9) inside anyway.

    - the tube: ``A_K Z ⊕ D ⊕ A_K D ⊆ Z`` (checked on Z scaled to unit size);
    - each terminal set X_N = Omega ⊕ x_sr: Omega is RPI for ``q+ = A_K q + d~``,
      ``d~ ∈ D ⊕ (E + B F) Psi ⊕ (A - I) x_sr``; ``X_N ⊆ X ⊖ Z``; the terminal law
      ``K (x - x_sr) [+ F psi]`` maps X_N × Psi into ``(U ⊖ KZ) ⊖ KD``.

    Raises ``DesignVerificationError`` naming the condition that fails.
    """
    m = design.model
    A_K = design.A_K
    margins: dict[str, float] = {}
    D = design.D
    scale = float(np.max(np.abs(np.concatenate([D.lb, D.ub])))) or 1.0
    D_unit = Zonotope.from_box(Box(D.lb / scale, D.ub / scale))
    W_unit = D_unit.minkowski_sum(D_unit.linear_map(A_K))
    Z_unit = HPolytope(design.Z.H, design.Z.h / scale, normalize=False)
    margins["tube"] = check_rpi(A_K, Z_unit, W_unit)
    lo, hi = design.psi_bound
    psi_mid, psi_half = np.full(m.p, 0.5 * (lo + hi)), 0.5 * (hi - lo)
    Xt, Us = design.X_tight, design.U_supervisor
    n = m.n
    I = np.eye(n)
    for name, T in design.terminal_sets.items():
        x_sr = design.safe_references[name]
        Omega = T.translate(-x_sr)
        margins[f"terminal {name}: RPI"] = check_rpi(A_K, Omega, design.terminal_disturbance(name))
        s = T.support(np.vstack([I, -I]))
        margins[f"terminal {name}: in X ⊖ Z"] = float(np.max(np.concatenate([s[:n] - Xt.ub, -s[n:] + Xt.lb])))
        KO = Omega.support(np.vstack([design.K, -design.K]))
        mm = design.K.shape[0]
        up, dn = KO[:mm].copy(), KO[mm:].copy()
        if design.F is not None:
            F = design.F
            spread = np.abs(F).sum(axis=1) * psi_half
            up += F @ psi_mid + spread
            dn += -(F @ psi_mid) + spread
        margins[f"terminal {name}: law in (U ⊖ KZ) ⊖ KD"] = float(np.max(np.concatenate([up - Us.ub, -dn + Us.lb])))
    for what, v in margins.items():
        if not v <= tol:
            raise DesignVerificationError(f"design fails '{what}' by {v:.3g}")
    return margins


_VERIFIED: set[str] = set()  # fingerprints of the designs that passed verify_design in this process


def ensure_verified(design: RSCADesign) -> None:
    """``verify_design`` once per design content in this process (memoised by ``fingerprint``,
    which covers everything the conditions depend on); raises ``DesignVerificationError``."""
    fp = design.fingerprint
    if fp not in _VERIFIED:
        verify_design(design)
        _VERIFIED.add(fp)


def _kz(design: RSCADesign):
    """K Z as a set with a support function (one LP per direction)."""

    class _Mapped:
        dim = design.K.shape[0]

        @staticmethod
        def support(C: np.ndarray) -> np.ndarray:
            return design.Z.support(np.atleast_2d(C) @ design.K)

    return _Mapped()


def _as_box(bound, n: int, what: str) -> Box:
    if isinstance(bound, Box):
        box = bound
    else:
        arr = np.asarray(bound, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{what} must be finite, got {bound!r}")
        if np.any(arr < 0):
            raise ValueError(f"{what} half-widths must be >= 0 (a box containing 0), got {bound!r}")
        box = Box.symmetric(arr if arr.ndim else float(arr), n)
    if box.dim != n:
        raise ValueError(f"{what} must have dimension {n}, got {box.dim}")
    if not box.contains_origin():
        raise ValueError(f"{what} must contain the origin, got lb={box.lb}, ub={box.ub}")
    return box


def design_tube_mpc(
    model: LinearModel,
    D: Box,
    X: Box,
    U: Box,
    terminal_regions: Callable[[Box], dict[str, tuple[Box, np.ndarray]]],
    psi_bound: tuple[float, float],
    *,
    Q: np.ndarray | None = None,
    R: np.ndarray | None = None,
    K: np.ndarray | None = None,
    horizon: int = 30,
    tube_box_margin: float = 0.05,
    curvature_feedforward: bool = False,
    between: tuple[int, ...] = (),
) -> RSCADesign:
    """Design the RSCA tube MPC for any linear model with box constraints.

    ``terminal_regions(Z_box)`` returns, for each terminal set, the state box it must lie in and
    its safe reference x_sr (for the lane: the epsilon-band at a road edge, placed from the
    tightened edge). Each terminal set X_N is the maximal set that is robust positively invariant
    for ``d~ in D ⊕ E Psi ⊕ (A - I) x_sr`` under ``u = K (x - x_sr)``, lies in that box ∩ (X ⊖ Z),
    and maps into ``(U ⊖ K Z) ⊖ K D``. These are the conditions the recursive-feasibility proof
    needs: the shifted Controller plan keeps its last state (in X_N) inside X ⊖ Z and its appended
    input K(x - x_sr) inside U ⊖ KZ.

    ``curvature_feedforward`` (an extension of the paper, off by default): the terminal law becomes
    ``u = K (x - x_sr) + F psi`` with ``F = -argmin ||E + B F||`` (least squares), which cancels
    most of the road's effect, since psi is known at every step. The terminal set is then RPI for
    ``d~ in D ⊕ (E + B F) Psi ⊕ (A - I) x_sr`` and maps into ``((U ⊖ KZ) ⊖ KD) ⊖ F Psi``; the
    proof is unchanged (the appended candidate input uses the known psi of its step).

    ``between``: state components whose bounds hold between samples too (continuous time,
    ``between.py``); the terminal bands are then placed, and the terminal sets lie, inside the
    room the filter keeps on those components for the motion between samples (``between_room``).
    """
    n, m = model.n, model.m
    Q = np.eye(n) if Q is None else np.atleast_2d(np.asarray(Q, dtype=float))
    R = 0.1 * np.eye(m) if R is None else np.atleast_2d(np.asarray(R, dtype=float))
    if Q.shape != (n, n) or R.shape != (m, m):
        raise ValueError(f"Q must be ({n}, {n}) and R ({m}, {m}); got {Q.shape} and {R.shape}")
    K_lqr, P = lqr_gain(model.A, model.B, Q, R)
    K = K_lqr if K is None else np.atleast_2d(np.asarray(K, dtype=float))
    if K.shape != (m, n):
        raise ValueError(f"K must have shape ({m}, {n}), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"K must be finite, got {K}")
    A_K = closed_loop(model.A, model.B, K)
    if not (isinstance(horizon, int) and horizon >= 2):
        raise ValueError(f"horizon must be an integer >= 2, got {horizon!r}")
    lo, hi = (float(v) for v in psi_bound)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise ValueError(f"psi_bound must be a finite interval (lo <= hi), got {psi_bound!r}")

    tube: TubeSet = tube_set(A_K, D, box_margin=tube_box_margin)
    Z = tube.Z
    proto = RSCADesign(model, K, P, Q, R, horizon, D, Z, X, U, {}, {}, (lo, hi))
    U_sup = proto.U_supervisor
    for name, box in (("X ⊖ Z", proto.X_tight), ("U ⊖ KZ ⊖ KD", U_sup)):
        if np.any(box.lb > box.ub):
            raise EmptySetError(f"tightened constraint set {name} is empty: the disturbance box D is too large")
    Zb, X_room = _room_between(proto, between)
    psi_mid, psi_half = np.full(model.p, 0.5 * (lo + hi)), 0.5 * (hi - lo)
    F = None
    E_eff, U_term = model.E, U_sup
    if curvature_feedforward:
        F = -np.linalg.lstsq(model.B, model.E, rcond=None)[0]  # (m, p)
        E_eff = model.E + model.B @ F
        try:
            U_term = U_sup.pontryagin_difference(Zonotope(F @ psi_mid, F * psi_half))
        except EmptySetError as exc:
            raise DesignEnvelopeError(f"the curvature feedforward F Psi exceeds the input set ({exc})") from exc
    D_tilde = Zonotope.from_box(D).minkowski_sum(Zonotope(E_eff @ psi_mid, E_eff * psi_half))
    terminal_sets, refs = _terminal_sets(model, A_K, K, terminal_regions(Zb), X_room, U_term, D_tilde)
    diagnostics = {
        "support_excess": tube.support_excess,
        "tube_rpi_margin": tube.rpi_margin,
        "mrpi_box_half_widths": (0.5 * (tube.mrpi_box.ub - tube.mrpi_box.lb)).tolist(),
        "tube_box_margin": tube_box_margin,
        "curvature_feedforward": bool(curvature_feedforward),
    }
    design = RSCADesign(model, K, P, Q, R, horizon, D, Z, X, U, terminal_sets, refs, (lo, hi), diagnostics, F)
    ensure_verified(design)  # a fresh design passes the same LP checks as a loaded one
    return design


def _room_between(proto: RSCADesign, between: tuple[int, ...]) -> tuple[Box, Box]:
    """``(Z box for placing bands, X ⊖ Z where a terminal set may lie)``: with ``between``
    (continuous time) both moved by the room the filter keeps for the motion between samples."""
    Zb, X_room = proto.Z_box, proto.X_tight
    if not between:
        return Zb, X_room
    from .between import between_room  # the filters' layer; imported only for such designs

    lb_r, ub_r = Zb.lb.copy(), Zb.ub.copy()
    room_lb, room_ub = X_room.lb.copy(), X_room.ub.copy()
    for c in between:
        up, down = between_room(proto, c)
        ub_r[c] += up
        lb_r[c] -= down
        room_ub[c] -= up
        room_lb[c] += down
    return Box(lb_r, ub_r), Box(room_lb, room_ub)


def _terminal_sets(model, A_K, K, regions: dict, X_room: Box, U_term: Box, D_tilde):
    """The maximal RPI terminal set of each ``(band, x_sr)`` region inside ``X_room``, and the x_sr."""
    n = model.n
    terminal_sets: dict[str, HPolytope] = {}
    refs: dict[str, np.ndarray] = {}
    for name, (band, x_sr) in regions.items():
        x_sr = np.asarray(x_sr, dtype=float)
        shift = (model.A - np.eye(n)) @ x_sr
        try:
            region = Box(np.maximum(band.lb, X_room.lb), np.minimum(band.ub, X_room.ub))
        except EmptySetError as exc:
            raise DesignEnvelopeError(f"terminal set '{name}': its band lies outside X ⊖ Z ({exc})") from exc
        terminal_sets[name] = terminal_set(
            A_K, K, x_sr, region, U_term, D_tilde.translate(shift), what=f"terminal set '{name}'"
        )
        refs[name] = x_sr
    return terminal_sets, refs


def _edge_margin(Z_box: Box, side: str) -> float:
    """How far the tube reaches towards the ``side`` road edge in e_y (m)."""
    return float(Z_box.ub[0]) if side == "upper" else float(-Z_box.lb[0])


def design_rsca(
    model: LinearModel,
    disturbance_bound: float | np.ndarray | Box = 1e-2,
    *,
    curvature_bound: float = DEFAULT_CURVATURE_BOUND,
    psi_bound: tuple[float, float] | None = None,
    constraints: LaneConstraints = LaneConstraints(),
    Q: np.ndarray | None = None,
    R: np.ndarray | None = None,
    K: np.ndarray | None = None,
    horizon: int = 30,
    tube_box_margin: float = 0.05,
    curvature_feedforward: bool = False,
    between: tuple[int, ...] = (),
    terminal_family: tuple[str, ...] = DEFAULT_TERMINAL_FAMILY,
    terminal_references: dict[str, float] | None = None,
    cache: bool = True,
) -> RSCADesign:
    """The paper's RSCA design for the lane-keeping model (Sec. V-VI).

    ``disturbance_bound``: D as a scalar ``d`` (|d_i| <= d), a vector of half-widths, or any
    ``Box`` containing 0. ``curvature_bound`` |kappa| (1/m) gives Psi = vx [-kappa, kappa]
    (override with ``psi_bound`` in rad/s). Defaults: Q = I, R = 0.1, LQR K, N = 30,
    epsilon = 0.5 m, R/2 = 8 m. Terminal sets "upper" and "lower" sit at the safe references
    e_y = ±(R/2 - w/2 - epsilon/2). Raises ``DesignEnvelopeError`` naming speed, disturbance and
    curvature if a terminal set does not exist. ``curvature_feedforward=True`` uses the terminal
    law ``u = K (x - x_sr) + F psi`` (see ``design_tube_mpc``; off by default, as in the paper). The epsilon-band is measured from the road edge
    tightened by Z (``R/2 - w/2 - max_{z in Z} z_ey``), so every terminal set lies in X ⊖ Z; with
    D = {0} this is exactly the paper's band. Cached in ``cache_dir()`` when ``cache``.

    ``terminal_family``: the terminal sets to compute, by name: "upper" and "lower" (the paper's
    edge bands), "centre" (the band ``|e_y| <= epsilon/2`` around the centre line, which lets a
    plan end between obstacles on both sides), "upper-2m" / "lower-2m" (the same band around
    e_y = ±2 m), and any name of ``terminal_references`` (``{name: e_y}``, a band of width epsilon
    around that e_y in m). Each is the maximal RPI set under the same conditions; which one a plan
    may end in is decided per step (``rsca.py``).
    """
    D, psi_bound = _lane_inputs(model, disturbance_bound, curvature_bound, psi_bound)
    inputs = {
        "version": __version__,
        "model": model,
        "D_lb": D.lb,
        "D_ub": D.ub,
        "psi": tuple(psi_bound),
        "constraints": constraints,
        "Q": None if Q is None else np.asarray(Q, float),
        "R": None if R is None else np.asarray(R, float),
        "K": None if K is None else np.asarray(K, float),
        "N": horizon,
        "margin": tube_box_margin,
        "ff": bool(curvature_feedforward),
        "terminals": list(terminal_family),
        "references": dict(sorted((terminal_references or {}).items())),
    }
    if between:  # only then: the keys of every other design stay as they were
        inputs["between"] = [int(c) for c in between]
    if cache:
        key = design_cache.cache_key(inputs)
        if key in _MEMO:
            return _MEMO[key]
        path = cache_dir() / f"{key}.npz"
        cached = design_cache.load(path, inputs, _decode, lambda d, meta: _check_entry(d, inputs))
        if cached is not None:
            _MEMO[key] = cached
            return cached
    ts = model.ts
    X = constraints.state_box(ts)
    U = constraints.input_box()
    regions = _lane_regions(constraints, ts, terminal_family, terminal_references)
    try:
        design = design_tube_mpc(
            model,
            D,
            X,
            U,
            terminal_regions=regions,
            psi_bound=psi_bound,
            Q=Q,
            R=R,
            K=K,
            horizon=horizon,
            tube_box_margin=tube_box_margin,
            curvature_feedforward=curvature_feedforward,
            between=tuple(between),
        )
    except EmptySetError as exc:
        kappa = max(abs(psi_bound[0]), abs(psi_bound[1])) / model.vx if model.vx else float("nan")
        raise DesignEnvelopeError(
            f"no RSCA design at vx = {model.vx} m/s, disturbance box ±{np.max(np.abs(D.ub)):.3g}, "
            f"curvature |kappa| <= {kappa:.4g} 1/m (psi_dot_des in [{psi_bound[0]:.4g}, {psi_bound[1]:.4g}] rad/s): {exc}"
        ) from exc
    if cache:
        design_cache.store(path, design.to_bytes({"inputs": design_cache.canonical(inputs)}))
        _MEMO[key] = design
    return design


def _lane_inputs(model, disturbance_bound, curvature_bound: float, psi_bound) -> tuple[Box, tuple[float, float]]:
    """D as a box and Psi (rad/s) of a lane-keeping design, checked (``design_rsca``)."""
    if not isinstance(model, LinearModel):
        raise TypeError(f"model must be a LinearModel, got {type(model).__name__}")
    if model.n != 4 or model.m != 1 or model.p != 1:
        raise ValueError("design_rsca is the lane-keeping design (n=4, m=1, p=1); use design_tube_mpc for other models")
    D = _as_box(disturbance_bound, model.n, "disturbance_bound")
    if psi_bound is None:
        if model.vx is None:
            raise ValueError("the model has no speed vx: give psi_bound (rad/s) explicitly")
        if not (math.isfinite(curvature_bound) and curvature_bound >= 0):
            raise ValueError(f"curvature_bound must be >= 0 and finite (1/m), got {curvature_bound!r}")
        psi_bound = (-model.vx * curvature_bound, model.vx * curvature_bound)
    return D, psi_bound


def _lane_regions(
    constraints: LaneConstraints, ts: float, terminal_family, terminal_references: dict[str, float] | None
) -> Callable[[Box], dict[str, tuple[Box, np.ndarray]]]:
    """``terminal_regions`` of ``design_tube_mpc`` for the lane: each terminal set's band and x_sr."""
    refs = {**BAND_TERMINALS, **(terminal_references or {})}
    family = tuple(terminal_family)
    if not family or len(set(family)) != len(family):
        raise ValueError(f"terminal_family must name distinct terminal sets, got {terminal_family!r}")
    for name in family:
        if name not in (*EDGE_TERMINALS, *refs):
            raise ValueError(
                f"unknown terminal set {name!r}: use {', '.join((*EDGE_TERMINALS, *BAND_TERMINALS))} "
                "or a terminal_references name"
            )

    def regions(zb: Box) -> dict[str, tuple[Box, np.ndarray]]:
        out = {}
        for name in family:
            if name in EDGE_TERMINALS:
                out[name] = (
                    constraints.safe_band(ts, name, _edge_margin(zb, name)),
                    constraints.safe_reference(name, _edge_margin(zb, name)),
                )
            else:
                centre = float(refs[name])
                out[name] = (constraints.band_at(ts, centre), np.array([centre, 0.0, 0.0, 0.0]))
        return out

    return regions


_MEMO: dict[str, RSCADesign] = {}  # designs of this process, by the cache key of every input


def _check_entry(design: RSCADesign, inputs: dict) -> None:
    """A cached design must be the design of ``inputs``: its own model, D, X, U, weights and
    horizon equal them, and its sets pass ``verify_design`` (raises otherwise)."""
    model: LinearModel = inputs["model"]
    c: LaneConstraints = inputs["constraints"]
    same = (
        np.array_equal(design.model.A, model.A)
        and np.array_equal(design.model.B, model.B)
        and np.array_equal(design.model.E, model.E)
        and design.model.ts == model.ts
        and design.model.vx == model.vx
        and np.array_equal(design.D.lb, inputs["D_lb"])
        and np.array_equal(design.D.ub, inputs["D_ub"])
        and np.array_equal(design.X.lb, c.state_box(model.ts).lb)
        and np.array_equal(design.X.ub, c.state_box(model.ts).ub)
        and np.array_equal(design.U.ub, c.input_box().ub)
        and np.array_equal(design.U.lb, c.input_box().lb)
        and np.array_equal(design.Q, np.eye(model.n) if inputs["Q"] is None else np.atleast_2d(inputs["Q"]))
        and np.array_equal(design.R, 0.1 * np.eye(model.m) if inputs["R"] is None else np.atleast_2d(inputs["R"]))
        and (inputs["K"] is None or np.array_equal(design.K, np.atleast_2d(inputs["K"])))
        and design.horizon == inputs["N"]
        and design.psi_bound == tuple(float(v) for v in inputs["psi"])
        and (design.F is not None) == inputs["ff"]
        and list(design.terminal_sets) == inputs["terminals"]
    )
    if not same:
        raise ValueError("its model, D, X, U, horizon or Psi differ from the requested ones")
    ensure_verified(design)
