"""Lateral error dynamics of a car at constant speed (paper Section III).

States ``x = [e_y, de_y, e_psi, de_psi]`` (m, m/s, rad, rad/s), input the front steering
angle ``delta`` (rad), and the road's yaw rate ``psi_dot_des`` (rad/s) entering through ``E``.
The continuous model (Rajamani 2012, p. 36) is discretised exactly: zero-order hold on
``delta`` and ``psi_dot_des`` together, via the matrix exponential of the augmented matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from scipy.linalg import expm

__all__ = ["LinearModel", "VehicleParams", "continuous_lateral_model", "lateral_error_model"]


@dataclass(frozen=True)
class VehicleParams:
    """Vehicle parameters of the paper's Table I (SI units)."""

    C_af: float = 153_000.0  # front cornering stiffness, N/rad
    C_ar: float = 191_000.0  # rear cornering stiffness, N/rad
    l_f: float = 1.3  # CoG to front axle, m
    l_r: float = 1.7  # CoG to rear axle, m
    I_z: float = 5250.0  # yaw inertia, kg m^2
    m: float = 2500.0  # mass, kg
    w: float = 1.8  # vehicle width, m

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"VehicleParams.{f.name} must be a positive finite number, got {value!r}")

    @property
    def wheelbase(self) -> float:
        """Distance between the axles, m."""
        return self.l_f + self.l_r


@dataclass(frozen=True)
class LinearModel:
    """Discrete-time model ``x+ = A x + B u + E w + d`` with sampling time ``ts`` (s).

    Shapes: ``A (n, n)``, ``B (n, m)``, ``E (n, p)``. ``vx`` is the speed the model was built
    for (m/s), or ``None`` for a model that is not speed dependent.
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    ts: float
    vx: float | None = None

    def __post_init__(self) -> None:
        A, B, E = (np.asarray(M, dtype=float) for M in (self.A, self.B, self.E))
        n = A.shape[0]
        if A.ndim != 2 or A.shape != (n, n):
            raise ValueError(f"A must be square, got shape {A.shape}")
        if B.ndim != 2 or B.shape[0] != n:
            raise ValueError(f"B must have shape ({n}, m), got {B.shape}")
        if E.ndim != 2 or E.shape[0] != n:
            raise ValueError(f"E must have shape ({n}, p), got {E.shape}")
        for name, M in (("A", A), ("B", B), ("E", E)):
            if not np.all(np.isfinite(M)):
                raise ValueError(f"{name} contains non-finite entries: {M}")
        if not (math.isfinite(self.ts) and self.ts > 0):
            raise ValueError(f"ts must be a positive finite number of seconds, got {self.ts!r}")
        for name, M in (("A", A), ("B", B), ("E", E)):
            M.setflags(write=False)
            object.__setattr__(self, name, M)

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    @property
    def p(self) -> int:
        """Dimension of the known exogenous input (the preview ``psi_dot_des``)."""
        return self.E.shape[1]

    def step(
        self, x: np.ndarray, u: np.ndarray, w: np.ndarray | float = 0.0, d: np.ndarray | float = 0.0
    ) -> np.ndarray:
        """One step ``A x + B u + E w + d``; shapes ``(n,)``, ``(m,)``, ``(p,)``, ``(n,)``."""
        return self.A @ x + self.B @ np.atleast_1d(u) + self.E @ np.atleast_1d(w) + d


def continuous_lateral_model(
    vx: float, params: VehicleParams = VehicleParams()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous matrices ``(Ac (4,4), Bc (4,1), Ec (4,1))`` of the paper's equation (Con_model).

    The coefficients a..h are exactly as printed in Section III; ``vx`` in m/s.
    """
    if not (isinstance(vx, (int, float)) and math.isfinite(vx) and vx > 0):
        raise ValueError(f"speed vx must be a positive finite number in m/s, got {vx!r}")
    C_af, C_ar, l_f, l_r, I_z, m = params.C_af, params.C_ar, params.l_f, params.l_r, params.I_z, params.m
    a = -(2 * C_af + 2 * C_ar) / (m * vx)
    b = +(2 * C_af + 2 * C_ar) / m
    c = (-2 * C_af * l_f + 2 * C_ar * l_r) / (m * vx)
    d = -(2 * C_af * l_f - 2 * C_ar * l_r) / (I_z * vx)
    e = (2 * C_af * l_f - 2 * C_ar * l_r) / I_z
    f = -(2 * C_af * l_f**2 + 2 * C_ar * l_r**2) / (I_z * vx)
    g = -(2 * C_af * l_f - 2 * C_ar * l_r) / (m * vx) - vx
    h = -(2 * C_af * l_f**2 + 2 * C_ar * l_r**2) / (I_z * vx)
    Ac = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, a, b, c], [0.0, 0.0, 0.0, 1.0], [0.0, d, e, f]])
    Bc = np.array([[0.0], [2 * C_af / m], [0.0], [2 * C_af * l_f / I_z]])
    Ec = np.array([[0.0], [g], [0.0], [h]])
    return Ac, Bc, Ec


def lateral_error_model(vx: float, ts: float = 0.1, params: VehicleParams = VehicleParams()) -> LinearModel:
    """Exact zero-order-hold discretisation of the lateral error model at speed ``vx`` (m/s).

    ``expm(ts * [[Ac, Bc, Ec], [0, 0, 0]]) = [[A, B, E], [0, I, 0]]``, so ``delta`` and
    ``psi_dot_des`` are both held constant over each sampling interval of ``ts`` seconds.
    """
    if not (isinstance(ts, (int, float)) and math.isfinite(ts) and ts > 0):
        raise ValueError(f"sampling time ts must be a positive finite number of seconds, got {ts!r}")
    Ac, Bc, Ec = continuous_lateral_model(vx, params)
    n, m, p = 4, 1, 1
    M = np.zeros((n + m + p, n + m + p))
    M[:n, :n] = Ac
    M[:n, n : n + m] = Bc
    M[:n, n + m :] = Ec
    Phi = expm(M * ts)
    return LinearModel(A=Phi[:n, :n], B=Phi[:n, n : n + m], E=Phi[:n, n + m :], ts=float(ts), vx=float(vx))
