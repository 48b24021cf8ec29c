"""The paper's guarantees as closed-loop tests with worst-case (vertex) disturbances."""

import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym.obstacles import Obstacle, lane_schedule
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
    f = RSCA(des)
    f.reset(np.zeros(4), sch)
    sup = f._sup_mpc
    fb = _FailingBackend(DAQPBackend())
    fb.setup(sup.H, sup.G, sup.nu)
    sup.backend = fb
    x = np.zeros(4)
    dec = f.certify(x, np.array([0.02]), 0)
    assert dec.mode == "operating"
    x = des.model.A @ x + des.model.B @ dec.u_applied
    fb.fail = True
    dec = f.certify(x, np.array([0.3]), 1)
    assert dec.detection and dec.solver_status == "error:injected"
    assert dec.u_applied[0] != pytest.approx(0.3)


def test_controller_infeasible_is_counted_and_falls_back_to_the_plan():
    """An empty state set at t = 30 (beyond the Controller's reach at reset) breaks the theory's
    assumptions on purpose: the Controller becomes infeasible at k = 2 and must fall back."""
    des, sch = _straight()
    sch.lb[30, 0] = 5.0
    sch.ub[30, 0] = -5.0  # X_30 is empty
    f = RSCA(des)
    x = np.zeros(4)
    f.reset(x, sch)
    decs = []
    for k in range(4):
        dec = f.certify(x, np.array([0.4]), k)
        decs.append(dec)
        assert des.U.contains(dec.u_applied)
        x = des.model.A @ x + des.model.B @ dec.u_applied
    assert decs[0].detection  # the Supervisor sees X_30 from k = 0
    assert decs[1].mode == "controller" and decs[1].feasible
    assert decs[2].controller_failure and not decs[2].feasible
    assert f.stats.controller_failures >= 1
    assert decs[2].u_applied[0] != pytest.approx(0.4)  # never the raw input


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


@pytest.mark.parametrize("cls", [RSCA, SCA])
def test_preview_update_equals_a_full_rebind(cls):
    """A schedule that changes only the preview every step (same X_t arrays) takes the fast path;
    it must decide exactly what a full re-bind of the same schedule decides."""
    des, sch = _straight(T=120, obstacles=[Obstacle.centered(60.0, 5.0, 2.0)])
    fast, full = cls(des), cls(des)
    rng = np.random.default_rng(5)
    x = np.zeros(4)
    fast.reset(x, sch)
    full.reset(x, sch)
    lo, hi = des.psi_bound
    psi = np.zeros((sch.T, 1))
    modes = set()
    for k in range(100):
        psi = psi.copy()
        psi[k:] = np.clip(psi[k:] + rng.uniform(-0.002, 0.002, size=(sch.T - k, 1)), lo, hi)
        shared = ConstraintSchedule(sch.lb, sch.ub, psi, sch.terminal)
        copied = ConstraintSchedule(sch.lb.copy(), sch.ub.copy(), psi.copy(), sch.terminal)
        u_o = np.array([0.1 if k % 20 < 10 else -0.05])
        a = fast.certify(x, u_o, k, constraints=shared)
        b = full.certify(x, u_o, k, constraints=copied)
        assert a.mode == b.mode and a.detection == b.detection, k
        np.testing.assert_allclose(a.u_applied, b.u_applied, rtol=0, atol=1e-9)
        assert (a.plan is None) == (b.plan is None), k
        if a.plan is not None:  # the plans depend on every entry of the preview window
            np.testing.assert_allclose(a.plan, b.plan, rtol=0, atol=1e-9)
        modes.add(a.mode)
        x = des.model.A @ x + des.model.B @ a.u_applied + des.model.E[:, 0] * psi[k]
    assert fast._stale and "operating" in modes and len(modes) > 1  # both paths saw detections
    # None after preview updates re-binds the last schedule instead of using stale rows
    c = fast.certify(x, np.array([0.0]), 100)
    d = full.certify(x, np.array([0.0]), 100)
    assert c.mode == d.mode and not fast._stale
    np.testing.assert_allclose(c.u_applied, d.u_applied, rtol=0, atol=1e-9)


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
