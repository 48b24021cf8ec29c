"""The paper's guarantees as closed-loop tests with worst-case (vertex) disturbances."""

import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym.corridors import lane_schedule
from rsca_gym.obstacles import Obstacle
from rsca_gym.qp import QPResult
from rsca_gym.rsca import RSCA, SCA, ConstraintSchedule, InfeasibleStartError

from .helpers import SPEEDS, C, make_scenario, policy_fn, run_episode

LEVELS = (1e-2, 1e-3, 1e-4)
POLICIES = ("toward_obstacle", "bang_bang", "edge_upper", "edge_lower", "centre")


@pytest.fixture(scope="module")
def grid():
    return {(v, d): rg.design_rsca(rg.lateral_error_model(v), d) for v in SPEEDS for d in LEVELS}


def _campaign(grid, level, n_episodes, seed, handback, filter_cls=RSCA):
    rng = np.random.default_rng(seed)
    filters = {}
    totals = dict(
        episodes=0,
        violations=0,
        detections=0,
        controller_failures=0,
        backup_outside_U=0,
        backup_next_state_violations=0,
        controller_infeasible_after_detection=0,
        skipped=0,
    )
    i = 0
    while totals["episodes"] < n_episodes:
        vx, obs, steps = make_scenario(rng)
        des = grid[(vx, level)]
        key = (vx, level)
        if key not in filters:
            filters[key] = filter_cls(des, handback=handback)
        pol = policy_fn(POLICIES[i % len(POLICIES)], rng, des.U.ub[0])
        i += 1
        res = run_episode(filters[key], des, [obs], steps, pol, rng)
        if res is None:
            totals["skipped"] += 1
            continue
        totals["episodes"] += 1
        for f in (
            "violations",
            "detections",
            "controller_failures",
            "backup_outside_U",
            "backup_next_state_violations",
            "controller_infeasible_after_detection",
        ):
            totals[f] += getattr(res, f)
    return totals


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("handback", ["never", "certified"])
def test_rsca_zero_violations_adversarial_vertex(grid, level, handback):
    """Corollary + Theorem + closed loop: 200 episodes per level, adversarial agents, vertex noise."""
    t = _campaign(
        grid, level, 200 if handback == "never" else 100, seed=int(1e6 * level) + len(handback), handback=handback
    )
    assert t["detections"] > 50, t  # the adversaries do trigger the shield
    assert t["backup_outside_U"] == 0, t  # Corollary, part 1
    assert t["backup_next_state_violations"] == 0, t  # Corollary, part 2
    assert t["controller_infeasible_after_detection"] == 0, t  # Theorem
    assert t["controller_failures"] == 0, t
    assert t["violations"] == 0, t


@pytest.mark.slow
@pytest.mark.parametrize("level", LEVELS)
def test_rsca_zero_violations_long(grid, level):
    t = _campaign(grid, level, 2000, seed=99 + int(1e5 * level), handback="never")
    assert t["violations"] == 0 and t["controller_failures"] == 0, t


def test_sca_failures_are_counted_not_hidden(grid):
    """The baseline is allowed to fail at d = 1e-2; count its failures and check consistency."""
    t = _campaign(grid, 1e-2, 100, seed=5, handback="never", filter_cls=SCA)
    print("SCA at 1e-2 over 100 adversarial episodes:", t)
    # every failure of the Controller MPC was counted as such
    assert t["controller_failures"] >= t["controller_infeasible_after_detection"]
    assert t["detections"] > 0


def _straight(vx=12.0, d=1e-2, T=150, obstacles=()):
    des = rg.design_rsca(rg.lateral_error_model(vx), d)
    return des, lane_schedule(C, 0.1, vx, T, list(obstacles))


def test_certified_operating_input_is_applied_unchanged():
    des, sch = _straight()
    f = RSCA(des)
    f.reset(np.zeros(4), sch)
    dec = f.certify(np.zeros(4), np.array([0.01]), 0)
    assert dec.mode == "operating" and not dec.intervened and not dec.detection
    np.testing.assert_array_equal(dec.u_applied, [0.01])
    assert dec.plan.shape == (des.horizon + 1, 4)
    assert dec.solver_status == "optimal" and dec.solve_time_s > 0


def test_detection_at_k0_uses_the_controller_plan_from_reset():
    """Move the obstacle closer until the start is barely feasible: steering away then detects at k = 0."""
    found = False
    for s_obs in np.arange(5.0, 40.0, 0.5):
        des, sch = _straight(obstacles=[Obstacle.centered(float(s_obs), 5.0, 2.0)])
        f = RSCA(des)
        x0 = np.zeros(4)
        try:
            f.reset(x0, sch)
        except InfeasibleStartError:
            continue
        dec = f.certify(x0, np.array([-des.U.ub[0]]), 0)  # full steering to the wrong side
        if not dec.detection:
            continue
        found = True
        assert dec.mode == "backup" and des.U.contains(dec.u_applied)
        x1 = des.model.A @ x0 + des.model.B @ dec.u_applied + des.D.ub
        dec1 = f.certify(x1, np.array([0.0]), 1)
        assert dec1.mode == "controller" and dec1.feasible
        break
    assert found


def test_infeasible_start_is_a_clear_error():
    des, sch = _straight(obstacles=[Obstacle.centered(3.0, 5.0, 2.5)])
    with pytest.raises(InfeasibleStartError, match=r"infeasible|outside"):
        RSCA(des).reset(np.zeros(4), sch)
    with pytest.raises(InfeasibleStartError, match="outside X_0"):
        RSCA(des).reset(np.array([7.5, 0, 0, 0]), _straight()[1])


def test_bad_operating_inputs():
    des, sch = _straight()
    f = RSCA(des)
    f.reset(np.zeros(4), sch)
    with pytest.raises(ValueError, match="finite"):
        f.certify(np.zeros(4), np.array([np.nan]), 0)
    with pytest.raises(ValueError, match="finite"):
        f.certify(np.zeros(4), np.array([np.inf]), 0)
    with pytest.raises(ValueError, match="shape"):
        f.certify(np.zeros(4), np.array([0.1, 0.2]), 0)
    with pytest.raises(ValueError, match="state"):
        f.certify(np.zeros(3), np.array([0.0]), 0)
    dec = f.certify(np.zeros(4), np.array([5.0]), 0)  # outside U: clipped and reported
    assert dec.clipped and dec.u_operating[0] == pytest.approx(des.U.ub[0])
    g = RSCA(des, input_policy="reject")
    g.reset(np.zeros(4), sch)
    with pytest.raises(ValueError, match="outside U"):
        g.certify(np.zeros(4), np.array([5.0]), 0)


class _FailingBackend:
    """A backend that errors on demand (to test the solver-error path)."""

    name = "failing"

    def __init__(self, inner):
        self.inner, self.fail = inner, False

    def setup(self, H, G, n_bounded):
        self.inner.setup(H, G, n_bounded)

    def solve(self, f, lower, upper):
        if self.fail:
            return QPResult("error:injected", None, 1e-6)
        return self.inner.solve(f, lower, upper)


def test_solver_error_is_a_detection_never_the_raw_input():
    from rsca_gym.qp import DAQPBackend

    des, sch = _straight()
    backends = []

    def factory(role):
        b = _FailingBackend(DAQPBackend())
        b.role = role
        backends.append(b)
        return b

    f = RSCA(des, solver=factory)
    f.reset(np.zeros(4), sch)
    x = np.zeros(4)
    dec = f.certify(x, np.array([0.02]), 0)
    assert dec.mode == "operating"
    x = des.model.A @ x + des.model.B @ dec.u_applied
    for b in backends:
        b.fail = b.role == "supervisor"
    dec = f.certify(x, np.array([0.3]), 1)
    assert dec.detection and dec.solver_status == "error:injected"
    assert dec.u_applied[0] != pytest.approx(0.3)


def test_controller_infeasible_is_counted_and_falls_back_to_the_plan():
    """A schedule handed over at k = 2 with an empty X_30 breaks the theory's assumptions on
    purpose (it shrinks X for steps already planned): every QP fails, and the filter must fall
    back to the shifted plan, never the raw input."""
    des, sch = _straight()
    f = RSCA(des)
    x = np.zeros(4)
    f.reset(x, sch)
    broken = ConstraintSchedule(sch.lb.copy(), sch.ub.copy(), sch.psi, sch.terminal, sch.label)
    broken.lb[30, 0], broken.ub[30, 0] = 5.0, -5.0  # X_30 is empty
    decs = []
    for k in range(5):
        dec = f.certify(x, np.array([0.4]), k, constraints=broken if k >= 2 else None)
        decs.append(dec)
        assert des.U.contains(dec.u_applied)
        x = des.model.A @ x + des.model.B @ dec.u_applied
    assert decs[2].detection  # the backup from the plan of k = 1
    assert decs[3].controller_failure and not decs[3].feasible
    assert f.stats.controller_failures >= 1
    assert all(d.u_applied[0] != pytest.approx(0.4) for d in decs[2:])  # never the raw input
    with pytest.raises(InfeasibleStartError, match="narrower than the tube at step 30"):
        RSCA(des).reset(np.zeros(4), broken)  # the same schedule is refused at a reset


def test_time_budget_exceeded_uses_backup():
    des, sch = _straight()
    f = RSCA(des, time_budget_s=1e-12)
    x = np.zeros(4)
    f.reset(x, sch)
    dec = f.certify(x, np.array([0.0]), 0)
    assert dec.detection and dec.solver_status == "timeout"


def test_same_seed_same_trajectory(grid):
    a = _campaign(grid, 1e-3, 5, seed=3, handback="never")
    b = _campaign(grid, 1e-3, 5, seed=3, handback="never")
    assert a == b


def test_invalid_options():
    des, _ = _straight()
    with pytest.raises(ValueError, match="handback"):
        RSCA(des, handback="sometimes")
    with pytest.raises(ValueError, match="time_budget"):
        RSCA(des, time_budget_s=0.0)
    with pytest.raises(RuntimeError, match="reset"):
        RSCA(des).certify(np.zeros(4), np.zeros(1), 0)


def test_certify_accepts_a_new_constraint_schedule():
    """An obstacle that appears mid-episode (passed as ``constraints``) is respected from then on."""
    des, sch = _straight(T=200)
    f = RSCA(des)
    x = np.zeros(4)
    f.reset(x, sch)
    late = lane_schedule(C, 0.1, 12.0, 200, [Obstacle.centered(70.0, 5.0, 2.0)])
    dets, violations = 0, 0
    for k in range(150):
        dec = f.certify(x, np.array([0.0]), k, constraints=late if k >= 10 else None)
        dets += dec.detection
        x = des.model.A @ x + des.model.B @ dec.u_applied
        violations += bool(np.any(x < late.lb[k + 1]) or np.any(x > late.ub[k + 1]))
    assert dets == 1 and violations == 0
    with pytest.raises(TypeError, match="ConstraintSchedule"):
        f.certify(x, np.array([0.0]), 150, constraints="road")
