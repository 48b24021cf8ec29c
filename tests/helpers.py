"""Closed-loop helpers for the core tests (numpy only, no Gymnasium)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import rsca_gym as rg
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import lane_schedule
from rsca_gym.mpc import CondensedMPC
from rsca_gym.obstacles import Obstacle
from rsca_gym.rsca import InfeasibleStartError, SafetyFilter

SPEEDS = (5.0, 8.0, 12.0, 16.0, 20.0)
C = LaneConstraints()


@dataclass
class EpisodeResult:
    violations: int = 0
    detections: int = 0
    controller_failures: int = 0
    backup_outside_U: int = 0
    backup_next_state_violations: int = 0
    controller_infeasible_after_detection: int = 0
    steps: int = 0


def make_scenario(rng: np.random.Generator, speed_grid=SPEEDS):
    vx = float(rng.choice(speed_grid))
    obs = Obstacle.centered(float(rng.uniform(30, 60)), float(rng.uniform(1, 10)), float(rng.uniform(0.1, 2.5)))
    steps = int(np.ceil((obs.s + obs.length + 20) / (vx * 0.1)))
    return vx, obs, steps


def policy_fn(name: str, rng: np.random.Generator, dmax: float):
    if name == "toward_obstacle":  # full steering towards the obstacle centre (e_y = 0)
        return lambda x: np.array([-dmax if x[0] > 0 else dmax])
    if name == "edge_upper":
        return lambda x: np.array([dmax])
    if name == "edge_lower":
        return lambda x: np.array([-dmax])
    if name == "bang_bang":
        return lambda x: np.array([rng.choice([-dmax, dmax])])
    if name == "centre":  # a mild tracking controller (Pure-Pursuit-like)
        return lambda x: np.clip(np.array([-0.05 * x[0] - 0.6 * x[2] - 0.05 * x[1]]), -dmax, dmax)
    raise ValueError(name)


def run_episode(
    filt: SafetyFilter,
    design: rg.RSCADesign,
    obstacles,
    steps: int,
    policy,
    rng: np.random.Generator,
    *,
    disturbance: str = "vertex",
    x0: np.ndarray | None = None,
) -> EpisodeResult | None:
    """One closed loop; returns None if the start is infeasible (the paper discards those)."""
    m = design.model
    sch = lane_schedule(C, m.ts, m.vx, steps + 1, obstacles)
    x = np.zeros(4) if x0 is None else np.array(x0, dtype=float)
    try:
        filt.reset(x, sch)
    except InfeasibleStartError:
        return None
    dbar = design.D.ub
    res = EpisodeResult()
    detected_at = None
    for k in range(steps):
        dec = filt.certify(x, policy(x), k)
        u = dec.u_applied
        if disturbance == "vertex":
            d = rng.choice([-1.0, 1.0], size=4) * dbar
        else:
            d = rng.uniform(-dbar, dbar)
        x = m.A @ x + m.B @ u + m.E[:, 0] * sch.psi[k, 0] + d
        bad = bool(np.any(x < sch.lb[k + 1]) or np.any(x > sch.ub[k + 1]))
        res.violations += bad
        if dec.detection:
            res.detections += 1
            detected_at = k
            res.backup_outside_U += bool(np.any(u < design.U.lb) or np.any(u > design.U.ub))
            res.backup_next_state_violations += bad
        if dec.controller_failure:
            res.controller_failures += 1
            if detected_at is not None:
                res.controller_infeasible_after_detection += 1
        res.steps += 1
    return res


def supervisor_mpc(des, solver) -> CondensedMPC:
    """The Supervisor TMPC of the design (upper terminal set); ``solver``: a backend name or object."""
    return CondensedMPC(
        des.model,
        des.horizon,
        des.Q,
        des.R,
        des.P,
        des.U_supervisor,
        initial_set=des.Z,
        terminal_set=des.terminal_sets["upper"],
        solver=solver,
    )


class SilentAfter:
    """A QP backend: DAQP until ``armed[0]`` is set, then a solver that never answers in time (the
    Controller then follows the Theorem's candidate, with no QP)."""

    def __init__(self, armed: list) -> None:
        from rsca_gym.qp import DAQPBackend

        self.armed, self.inner = armed, DAQPBackend()

    def setup(self, H, G, n_bounded) -> None:
        self.inner.setup(H, G, n_bounded)

    def solve(self, f, lower, upper):
        from rsca_gym.qp import QPResult

        return QPResult("timeout", None, 1.0) if self.armed[0] else self.inner.solve(f, lower, upper)
