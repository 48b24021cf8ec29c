"""Tests that make planted bugs fail (issue 18): the verification of every QP answer, the alignment
of every filter's constraint windows with the absolute steps, the horizons, and the set
operations with asymmetric sets (where swapped supports show)."""

from __future__ import annotations

import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import lane_corridors
from rsca_gym.mpc import SOLVER_MARGIN
from rsca_gym.obstacles import Obstacle
from rsca_gym.qp import INF, DAQPBackend, QPResult
from rsca_gym.rsca import RSCA, SCA, ConstraintSchedule, SCAx0
from rsca_gym.sets import Box, HPolytope, Zonotope
from rsca_gym.sets._lp import use_lp_backend

from .helpers import supervisor_mpc

C = LaneConstraints()
FILTERS = {"rsca": RSCA, "sca": SCA, "sca-x0": SCAx0}


class FaultyBackend:
    """A real DAQP solve whose answer is moved just past one bound and still reported "optimal".

    ``kind="input"``: u_0 ends ``eps`` past its (unshrunk) upper bound; ``kind="state"``: z moves
    along the first stage row with a finite upper bound until that row is ``eps`` past it.
    """

    name = "faulty"

    def __init__(self, kind: str, eps: float) -> None:
        self.inner, self.kind, self.eps, self.active = DAQPBackend(), kind, eps, True

    def setup(self, H, G, n_bounded):
        self.inner.setup(H, G, n_bounded)
        self.G, self.nb = np.asarray(G, dtype=float), n_bounded

    def solve(self, f, lower, upper):
        res = self.inner.solve(f, lower, upper)
        if not self.active or res.status != "optimal":
            return res
        z = np.array(res.z, dtype=float)
        if self.kind == "input":
            z[0] = upper[0] + SOLVER_MARGIN + self.eps  # the raw bound is the posed one + the margin
        else:
            rows = np.flatnonzero(upper[self.nb :] < INF / 2)
            r = int(rows[0])
            g = self.G[r]
            z = z + (upper[self.nb + r] + SOLVER_MARGIN + self.eps - g @ z) / (g @ g) * g
        return QPResult("optimal", z, res.solve_time_s)


def _design(vx=12.0, d=1e-2):
    return rg.design_rsca(rg.lateral_error_model(vx), d)


@pytest.mark.parametrize("kind", ["input", "state"])
@pytest.mark.parametrize("eps", [1e-3, 1e-8, 0.0])
def test_a_wrong_optimal_answer_is_unverified(kind, eps):
    des = _design()
    mpc = supervisor_mpc(des, FaultyBackend(kind, eps))
    sch = lane_corridors(C, 0.1, 12.0, 80)[0]
    ns = mpc.stage_indices.size
    lb = sch.lb[:ns] - des.Z_box.lb + SOLVER_MARGIN
    ub = sch.ub[:ns] - des.Z_box.ub - SOLVER_MARGIN
    sol = mpc.solve(np.zeros(4), lb, ub, np.zeros((des.horizon, 1)), shrunk=True)
    assert sol.status == "unverified" and not sol.feasible and sol.z is None
    mpc.backend.active = False
    assert mpc.solve(np.zeros(4), lb, ub, np.zeros((des.horizon, 1)), shrunk=True).feasible  # the real answer


class _Armed(FaultyBackend):
    """A ``FaultyBackend`` that injects its fault only once the shared switch names its role (the
    filter builds one problem per terminal set, lazily: later ones must be armed as well)."""

    def __init__(self, kind: str, role: str, switch: dict) -> None:
        super().__init__(kind, 1e-3)
        self.role, self.switch = role, switch

    @property
    def active(self) -> bool:
        return self.switch["role"] == self.role

    @active.setter
    def active(self, value: bool) -> None:
        pass


def _faulty_filter(cls, role: str, kind: str, **kw):
    switch = {"role": None}
    f = cls(_design(), solver=lambda r: _Armed(kind, r, switch), **kw)
    sch = lane_corridors(C, 0.1, 12.0, 150)

    def arm(which: str = role):
        switch["role"] = which

    return f, sch, arm


@pytest.mark.parametrize("cls", [RSCA, SCA, SCAx0])
@pytest.mark.parametrize("kind", ["input", "state"])
def test_an_unverified_supervisor_answer_is_a_detection_in_operating_mode(cls, kind):
    f, sch, arm = _faulty_filter(cls, "supervisor", kind)
    x = np.zeros(4)
    f.reset(x, sch)
    assert f.certify(x, np.array([0.02]), 0).mode == "operating"
    arm()
    dec = f.certify(x, np.array([0.02]), 1)
    assert dec.mode == "backup" and dec.detection and dec.solver_status == "unverified"
    assert dec.u_applied[0] != 0.02  # the agent's input is not applied


@pytest.mark.parametrize("cls", [RSCA, SCA, SCAx0])
@pytest.mark.parametrize("kind", ["input", "state"])
def test_unverified_answers_in_controller_mode_never_apply_the_agents_input(cls, kind):
    # the Supervisor's hand-back attempt is unverified: the agent stays overridden
    f, sch, arm = _faulty_filter(cls, "supervisor", kind, handback="certified")
    x = np.zeros(4)
    f.reset(x, sch)
    arm()
    dec = f.certify(x, np.array([0.02]), 0)
    assert dec.mode == "backup"
    dec = f.certify(x, np.array([0.02]), 1)
    assert dec.mode == "controller" and dec.feasible and dec.u_applied[0] != 0.02
    # the Controller's answer is unverified: the RSCA applies the Theorem's candidate (the
    # backup plan shifted, no Controller failure); the SCAs have no candidate: a Controller
    # failure and their fallback plan; never u_o
    f, sch, arm = _faulty_filter(cls, "controller", kind, handback="never")
    f.reset(x, sch)
    arm("supervisor")
    assert f.certify(x, np.array([0.02]), 0).mode == "backup"  # a detection ...
    arm("controller")
    dec = f.certify(x, np.array([0.02]), 1)  # ... and the Controller's answer is wrong
    if cls is RSCA:
        assert dec.mode == "controller" and dec.candidate and dec.feasible and not dec.controller_failure
        assert dec.plan_step == 0 and dec.plan_role == "controller"  # the plan the backup came from
    else:
        assert dec.mode == "controller" and dec.controller_failure and not dec.feasible
    assert dec.solver_status == "unverified" and dec.u_applied[0] != 0.02


# ------------------------------------------------------------------ alignment of the windows
def _step_change_schedule(T: int = 140) -> tuple[ConstraintSchedule, int]:
    """X_t with e_y <= 3 m from step 40 on and e_y >= -2.5 m from step 70 on (known times)."""
    X = C.state_box(0.1)
    lb, ub = np.tile(X.lb, (T, 1)), np.tile(X.ub, (T, 1))
    ub[40:, 0] = 3.0
    lb[70:, 0] = -2.5
    psi = 0.012 * np.sin(np.arange(T) / 9.0)  # a curved road, so the preview windows matter too
    return ConstraintSchedule(lb, ub, psi, None, label="step change"), 40


def _check_plan(dec, sch: ConstraintSchedule, des, robust: bool, x0_fixed: bool) -> int:
    """Every planned state against the constraints of its absolute step; returns entries checked."""
    N = des.horizon
    plan = dec.plan
    pad = sch.padded(N + 2)
    zl, zu = (des.Z_box.lb, des.Z_box.ub) if robust else (np.zeros(4), np.zeros(4))
    tol = 1e-9
    if dec.plan_role == "supervisor":
        assert plan.shape == (N + 1, 4)  # horizon N
        steps = dec.plan_step + 1 + np.arange(N + 1)
        stages = range(N) if robust else range(1, N + 1)
    else:
        assert plan.shape == (N, 4)  # horizon N - 1
        steps = dec.plan_step + np.arange(N)
        stages = range(N - 1) if robust else (range(0, N - 1) if x0_fixed else range(1, N))
    for i in stages:
        t = steps[i]
        assert np.all(plan[i] >= pad.lb[t] - zl - tol) and np.all(plan[i] <= pad.ub[t] - zu + tol), (
            dec.plan_role,
            dec.plan_step,
            i,
            plan[i],
            pad.lb[t],
            pad.ub[t],
        )
    if robust:
        assert des.terminal_sets[dec.terminal].contains(plan[-1], tol=tol)
    # the preview used for each prediction is that of its absolute step
    m = des.model
    if dec.plan_role == "supervisor" or robust:
        u = dec.solution.u_bar
        for i in range(plan.shape[0] - 1):
            nxt = m.A @ plan[i] + m.B @ u[i] + m.E[:, 0] * pad.psi[steps[i], 0]
            np.testing.assert_allclose(nxt, plan[i + 1], atol=1e-9)
    return len(stages)


@pytest.mark.parametrize("name", list(FILTERS))
def test_every_certified_plan_is_checked_against_its_absolute_steps(name):
    des = _design(12.0, 1e-3)
    robust = name == "rsca"
    sch, _ = _step_change_schedule()
    rng = np.random.default_rng(11)
    checked = {"supervisor": 0, "controller": 0}
    for handback in ("certified", "never"):
        f = FILTERS[name](des, handback=handback)
        x = np.zeros(4)
        f.reset(x, sch)
        for k in range(100):
            u = np.array([des.U.ub[0] if (k // 12) % 2 == 0 else -des.U.ub[0]])  # aggressive: full lock
            dec = f.certify(x, u, k)
            if dec.plan is not None and dec.feasible:
                checked[dec.plan_role] += _check_plan(dec, sch, des, robust, name == "sca-x0")
            x = des.model.A @ x + des.model.B @ dec.u_applied + des.model.E[:, 0] * sch.psi[k]
            x = x + rng.uniform(-1, 1, 4) * des.D.ub
    assert checked["supervisor"] > 500 and checked["controller"] > 500, checked


def test_the_alignment_holds_in_every_corridor_of_a_multi_obstacle_layout():
    des = _design(12.0, 1e-2)
    obstacles = (Obstacle.centered(40.0, 5.0, 2.0, -3.0), Obstacle.centered(75.0, 5.0, 2.0, 3.0))
    alts = lane_corridors(C, 0.1, 12.0, 140, obstacles, min_width=float(des.Z_box.ub[0] - des.Z_box.lb[0]))
    by_label = {a.label: a for a in alts}
    f = RSCA(des, handback="certified")
    x = np.zeros(4)
    f.reset(x, alts)
    rng = np.random.default_rng(2)
    corridors = set()
    for k in range(110):
        dec = f.certify(x, np.array([rng.choice([-1.0, 1.0]) * des.U.ub[0]]), k)
        if dec.plan is not None and dec.feasible:
            _check_plan(dec, by_label[dec.corridor], des, True, False)
            corridors.add(dec.corridor)
        x = des.model.A @ x + des.model.B @ dec.u_applied + rng.choice([-1.0, 1.0], 4) * des.D.ub
    assert len(corridors) >= 2


# --------------------------------------------------------------- asymmetric set operations
def test_box_pontryagin_difference_with_an_asymmetric_subtrahend_by_hand():
    d = Box([0, 0], [4, 4]).pontryagin_difference(Box([-1, 0], [0, 2]))
    np.testing.assert_array_equal(d.lb, [1, 0])
    np.testing.assert_array_equal(d.ub, [4, 2])
    z = Zonotope([0.5, -0.5], [[1.0, 0.0], [0.0, 0.5]])  # x in [-0.5, 1.5], y in [-1, 0]
    d = Box([0, 0], [4, 4]).pontryagin_difference(z)
    np.testing.assert_allclose(d.lb, [0.5, 1.0])
    np.testing.assert_allclose(d.ub, [2.5, 4.0])


def test_polytope_pontryagin_difference_with_an_asymmetric_box_by_hand():
    tri = HPolytope([[-1, 0], [0, -1], [1, 1]], [0, 0, 4])  # x >= 0, y >= 0, x + y <= 4
    d = tri.pontryagin_difference(Box([-1, 0], [0, 2]))  # x >= 1, y >= 0, x + y <= 2
    eye = np.eye(2)
    np.testing.assert_allclose(d.support(np.vstack([eye, -eye, [[1, 1]]])), [2, 1, -1, 0, 2], atol=1e-12)
    b = Box([0, 0], [4, 4]).to_hpolytope().pontryagin_difference(Box([-1, 0], [0, 2]))
    np.testing.assert_allclose(b.support(np.vstack([eye, -eye])), [4, 2, -1, 0], atol=1e-12)


def test_minkowski_sums_and_supports_of_asymmetric_sets_by_hand():
    s = Box([0, 0], [1, 2]).minkowski_sum(Box([-1, 0], [0, 3]))
    np.testing.assert_array_equal(s.lb, [-1, 0])
    np.testing.assert_array_equal(s.ub, [1, 5])
    z = Zonotope([1, 0], [[1], [0]]).minkowski_sum(Box([0, -1], [2, 0]))  # x in [0, 4], y in [-1, 0]
    eye = np.eye(2)
    np.testing.assert_allclose(z.support(np.vstack([eye, -eye])), [4, 0, 0, 1])
    z = Zonotope([1, 2], [[1, 1], [0, 2]])
    np.testing.assert_allclose(z.support([[1, 0], [0, 1], [-1, 0], [1, 1], [0, -1]]), [3, 4, 1, 7, 0])
    np.testing.assert_allclose(
        Box([-1, 0], [0, 2]).support([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1]]), [0, 1, 2, 0, 2]
    )


def test_design_with_an_asymmetric_disturbance_box_against_lp_support_values():
    D = Box([-2e-3, -1e-3, -5e-4, 0.0], [5e-4, 3e-3, 1e-3, 2e-3])
    des = rg.design_rsca(rg.lateral_error_model(12.0), D, cache=False)
    eye = np.eye(4)
    with use_lp_backend("highs"):
        s = float(np.max(np.abs(np.concatenate([D.lb, D.ub]))))
        Zu = HPolytope(des.Z.H, des.Z.h / s, normalize=False)  # unit scale: HiGHS's tolerance is meaningful
        hz = Zu.support(np.vstack([eye, -eye])) * s
        kz = Zu.support(np.vstack([des.K, -des.K]))[:, None].ravel() * s
    assert not np.allclose(hz[:4], hz[4:], rtol=1e-3)  # Z really is asymmetric here
    np.testing.assert_allclose(des.X_tight.ub, des.X.ub - hz[:4], rtol=0, atol=1e-9)
    np.testing.assert_allclose(des.X_tight.lb, des.X.lb + hz[4:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(des.U_controller.ub, des.U.ub - kz[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(des.U_controller.lb, des.U.lb + kz[1], rtol=0, atol=1e-9)
    K = des.K[0]
    kd_max = np.maximum(K * D.lb, K * D.ub).sum()
    kd_min = np.minimum(K * D.lb, K * D.ub).sum()
    np.testing.assert_allclose(des.U_supervisor.ub, des.U_controller.ub - kd_max, rtol=0, atol=1e-12)
    np.testing.assert_allclose(des.U_supervisor.lb, des.U_controller.lb - kd_min, rtol=0, atol=1e-12)
    np.testing.assert_allclose(des.X_minus_D.ub, des.X.ub - D.ub, rtol=0, atol=0)
    np.testing.assert_allclose(des.X_minus_D.lb, des.X.lb - D.lb, rtol=0, atol=0)
