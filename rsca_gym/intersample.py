"""Motion between two samples: bounds on one state component over ``[t, t + ts]`` (continuous time).

The plant holds ``u_t`` and ``psi_t`` over each step (zero-order hold) and its disturbance acts
linearly over the step, so for ``0 <= tau <= ts``

    x(t + tau) = Phi(tau) x_t + Gamma(tau) u_t + Gamma_E(tau) psi_t + (tau / ts) d_t,

with ``Phi(ts) = A``, ``Gamma(ts) = B``, ``Gamma_E(ts) = E`` (the model's exact discretisation).
The generator ``[[Ac, Bc, Ec], [0, 0, 0]]`` is the matrix logarithm of ``[[A, B, E], [0, I, 0]]``
divided by ts (checked: its exponential must give back A, B, E to 1e-10), so the motion between
samples is a function of the design's own (fingerprinted) model.

``InterSample`` evaluates component ``c`` (e_y for lane keeping) at ``n_sub + 1`` instants
``tau_j = j ts / n_sub`` (both samples included): ``y_j = C_j [x; u; psi] + (tau_j / ts) d_c``.
Between two consecutive instants the true value deviates from the straight line through them
by at most ``remainder = h^2 / 8 * max |y''|`` (h = ts / n_sub), where ``y''`` is linear in
``[x_t; u_t; psi_t]`` (the disturbance's linear part has no second derivative) and its maximum
over the design's X × U × Psi is computed on a grid of tau with a Lipschitz correction. Hence
if every instant's value lies in ``[lo + remainder, hi - remainder]``, the component stays in
``[lo, hi]`` over the whole interval (the bounds are an interval, so the straight lines stay in it).

For a tube plan ``x = x̄ + e``, ``u = ū + K e`` with ``e`` in a set S (Z, or Z ⊕ D at the step a
Supervisor plan starts from), ``y_j = C_j [x̄; ū; psi] + v_j e + (tau_j / ts) d_c`` with
``v_j = C_j^x + C_j^u K``: the plan is safe between its samples if its nominal values lie inside
the interval bounds moved in by ``h_S(±v_j) + (tau_j / ts) |d_c| + remainder`` (``tightening``).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm, logm

from .model import LinearModel
from .sets import Box

__all__ = ["DEFAULT_SUBSTEPS", "InterSample"]

DEFAULT_SUBSTEPS = 16  # instants per step beyond the first sample (remainder <= 6.5 mm at 5-20 m/s)
_GRID = 64  # tau grid per step for the maximum of |y''|


class InterSample:
    """The motion of state component ``component`` between samples (see the module docstring).

    ``C (n_sub + 1, n + m + p)``: the map of ``[x; u; psi]`` to the component at each instant;
    ``dfrac (n_sub + 1,)``: ``tau_j / ts``; ``remainder`` (state units): the bound between instants
    over ``X × U × Psi``.
    """

    def __init__(
        self,
        model: LinearModel,
        X: Box,
        U: Box,
        psi_bound: tuple[float, float],
        component: int = 0,
        n_sub: int = DEFAULT_SUBSTEPS,
    ) -> None:
        n, m, p, ts = model.n, model.m, model.p, model.ts
        if not (isinstance(n_sub, int) and n_sub >= 1):
            raise ValueError(f"n_sub must be an integer >= 1, got {n_sub!r}")
        if not 0 <= component < n:
            raise ValueError(f"component must be in [0, {n}), got {component!r}")
        size = n + m + p
        Phi = np.eye(size)
        Phi[:n, :n], Phi[:n, n : n + m], Phi[:n, n + m :] = model.A, model.B, model.E
        G = np.real(logm(Phi)) / ts
        G[n:] = 0.0  # inputs and preview are held: their rows of the generator are zero
        back = expm(G * ts)
        if not np.allclose(back[:n], Phi[:n], rtol=0, atol=1e-10):
            raise ValueError("the model is not the zero-order-hold discretisation of a continuous one (logm failed)")
        self.component, self.n_sub, self.ts = component, n_sub, ts
        self.n, self.m, self.p = n, m, p
        taus = ts * np.arange(n_sub + 1) / n_sub
        self.dfrac = taus / ts
        flows = _flows(G, ts / n_sub, n_sub + 1)  # expm(G tau_j), by powers of one step's expm
        self.C = np.array([F[component] for F in flows])  # (n_sub + 1, size)
        self.C[0] = np.eye(size)[component]  # exact at the samples themselves
        self.C[-1] = Phi[component]
        # max |y''(tau)| over the box X × U × Psi: y'' = e_c^T G^2 expm(G tau) [x; u; psi]
        lo = np.concatenate([X.lb, U.lb, np.full(p, psi_bound[0])])
        hi = np.concatenate([X.ub, U.ub, np.full(p, psi_bound[1])])
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        G2, G3 = G @ G, G @ G @ G
        grid_flows = _flows(G, ts / _GRID, _GRID + 1)
        q = np.array([(G2 @ F)[component] for F in grid_flows])
        dq = np.array([(G3 @ F)[component] for F in grid_flows])
        peak = np.max(np.abs(q @ mid) + np.abs(q) @ half)
        slope = np.max(np.abs(dq @ mid) + np.abs(dq) @ half)  # |d/dtau y''| bounds the grid error
        h = ts / n_sub
        self.second_derivative_bound = float(peak + slope * ts / _GRID / 2)
        self.remainder = float(h * h / 8.0 * self.second_derivative_bound * (1.0 + 1e-6))

    def tightening(self, K: np.ndarray, support, D: Box) -> tuple[np.ndarray, np.ndarray]:
        """``(up, down)`` (n_sub + 1,): how far the nominal values must stay inside the upper and
        lower interval bounds for a tube plan with error set S (``support(V) -> h_S`` per row of
        V) under the disturbance box D (its component ``c`` acts over the step, ``tau / ts`` of it)."""
        n, m = self.n, self.m
        V = self.C[:, :n] + self.C[:, n : n + m] @ K  # (n_sub + 1, n)
        up = support(V) + self.dfrac * max(float(D.ub[self.component]), 0.0) + self.remainder
        down = support(-V) + self.dfrac * max(float(-D.lb[self.component]), 0.0) + self.remainder
        return up, down

    def values(self, x: np.ndarray, u: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """The component at every instant of each step, ``(L, n_sub + 1)``, from states ``x (L, n)``,
        inputs ``u (L, m)`` and previews ``psi (L, p)`` (without the disturbance)."""
        return np.hstack([x, u, psi]) @ self.C.T


def _flows(G: np.ndarray, h: float, count: int) -> list[np.ndarray]:
    """``expm(G j h)`` for j = 0..count-1 as powers of ``expm(G h)`` (one matrix exponential; the
    rounding of the products, ~1e-15 relative, is far below every margin that uses them)."""
    step = expm(G * h)
    out = [np.eye(G.shape[0])]
    for _ in range(count - 1):
        out.append(out[-1] @ step)
    return out
