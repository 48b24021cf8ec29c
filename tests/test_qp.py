"""Each QP backend's feasibility verdict against an independent sparse LP (HiGHS).

The oracle poses the Supervisor TMPC's constraints in the non-condensed form (states and inputs
as variables, dynamics as equalities), so it shares no matrices with the condensed QP.
"""

import numpy as np
import pytest
from scipy.optimize import linprog

import rsca_gym as rg
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import lane_schedule
from rsca_gym.mpc import CondensedMPC
from rsca_gym.obstacles import Obstacle

from .helpers import supervisor_mpc

C = LaneConstraints()


def oracle_feasible(des, x_hat, stage_lb, stage_ub, psi, terminal) -> bool:
    m = des.model
    n, N = 4, des.horizon
    nx = (N + 1) * n
    nv = nx + N
    A_eq, b_eq = [], []
    for i in range(N):
        row = np.zeros((n, nv))
        row[:, (i + 1) * n : (i + 2) * n] = np.eye(n)
        row[:, i * n : (i + 1) * n] = -m.A
        row[:, nx + i] = -m.B[:, 0]
        A_eq.append(row)
        b_eq.append(m.E[:, 0] * psi[i])
    A_ub, b_ub = [], []
    Z = des.Z  # H_Z (x_hat - x0) <= h_Z
    row = np.zeros((Z.n_constraints, nv))
    row[:, :n] = -Z.H
    A_ub.append(row)
    b_ub.append(Z.h - Z.H @ x_hat)
    T = des.terminal_sets[terminal]
    row = np.zeros((T.n_constraints, nv))
    row[:, N * n : (N + 1) * n] = T.H
    A_ub.append(row)
    b_ub.append(T.h)
    bounds = []
    for i in range(N + 1):
        for j in range(n):
            bounds.append((stage_lb[i, j], stage_ub[i, j]) if i < N else (None, None))
    U = des.U_supervisor
    bounds += [(U.lb[0], U.ub[0])] * N
    res = linprog(
        np.zeros(nv),
        A_ub=np.vstack(A_ub),
        b_ub=np.concatenate(b_ub),
        A_eq=np.vstack(A_eq),
        b_eq=np.concatenate(b_eq),
        bounds=bounds,
        method="highs",
    )
    assert res.status in (0, 2), res.message
    return res.status == 0


@pytest.fixture(scope="module")
def setup():
    des = rg.design_rsca(rg.lateral_error_model(12.0), 1e-2)
    zb = des.Z_box
    sch = lane_schedule(C, 0.1, 12.0, 200, [Obstacle.centered(30.0, 6.0, 2.0)])
    return des, sch.lb - zb.lb, sch.ub - zb.ub


def _instance(setup, rng):
    des = setup[0]
    k = int(rng.integers(0, 40))
    x_hat = np.array([rng.uniform(-2, 2), rng.uniform(-3, 3), rng.uniform(-0.4, 0.4), rng.uniform(-1, 1)])
    psi = rng.uniform(*des.psi_bound, size=des.horizon) * rng.choice([0, 1])
    return k, x_hat, psi


@pytest.mark.parametrize("solver", ["daqp", "piqp"])
def test_verdicts_match_independent_lp(setup, solver):
    des, lbt, ubt = setup
    N = des.horizon
    mpc = supervisor_mpc(des, solver)
    rng = np.random.default_rng(7)
    counts = {"feasible": 0, "infeasible": 0, "marginal": 0}
    disagreements = []

    def check(k, x_hat, psi, tag):
        sol = mpc.solve(x_hat, lbt[k : k + N], ubt[k : k + N], psi[:, None])
        assert sol.status in ("optimal", "infeasible", "unverified"), sol.status
        truth = oracle_feasible(des, x_hat, lbt[k : k + N + 1], ubt[k : k + N + 1], psi, "upper")
        if sol.feasible != truth:
            disagreements.append((tag, k, x_hat, sol.status, truth))
        if sol.feasible:  # a certified plan satisfies every constraint
            xb = sol.x_bar
            assert np.all(xb[:N] >= lbt[k : k + N] - 1e-9) and np.all(xb[:N] <= ubt[k : k + N] + 1e-9)
            assert des.terminal_sets["upper"].contains(xb[N], tol=1e-9)
            assert des.Z.contains(x_hat - xb[0], tol=1e-9)
        return truth

    for _ in range(220):
        k, x_hat, psi = _instance(setup, rng)
        counts["feasible" if check(k, x_hat, psi, "random") else "infeasible"] += 1
    # marginal instances: bisect along e_y to the boundary, then step 0.1-5 mm to either side
    pairs = 0
    while pairs < 40:
        k, x_hat, psi = _instance(setup, rng)
        lo, hi = x_hat.copy(), x_hat.copy()
        hi[0] = 6.8  # beyond the tightened road edge: infeasible
        if not oracle_feasible(des, lo, lbt[k : k + N + 1], ubt[k : k + N + 1], psi, "upper"):
            continue
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if oracle_feasible(des, mid, lbt[k : k + N + 1], ubt[k : k + N + 1], psi, "upper"):
                lo = mid
            else:
                hi = mid
        step = rng.uniform(1e-4, 5e-3)
        for x in (lo - np.array([step, 0, 0, 0]), hi + np.array([step, 0, 0, 0])):
            check(k, x, psi, "marginal")
            counts["marginal"] += 1
        pairs += 1
    assert not disagreements, disagreements[:5]
    assert counts["feasible"] > 30 and counts["infeasible"] > 30, counts


def test_crossed_bounds_are_infeasible_not_stale(setup):
    """DAQP keeps old data on crossed bounds; the backend must say infeasible, not resolve."""
    des, lbt, ubt = setup
    N = des.horizon
    mpc = supervisor_mpc(des, "daqp")
    x = np.zeros(4)
    psi = np.zeros((N, 1))
    assert mpc.solve(x, lbt[:N], ubt[:N], psi).feasible
    lb = lbt[:N].copy()
    lb[5, 0] = ubt[5, 0] + 0.1  # an empty stage box
    assert mpc.solve(x, lb, ubt[:N], psi).status == "infeasible"
    assert mpc.solve(x, lbt[:N], ubt[:N], psi).feasible  # and recovers


def test_unknown_solver():
    des = rg.design_rsca(rg.lateral_error_model(12.0), 1e-2)
    with pytest.raises(ValueError, match="unknown QP solver"):
        CondensedMPC(des.model, 5, des.Q, des.R, des.P, des.U, initial_set=None, terminal_set=None, solver="osqp")
