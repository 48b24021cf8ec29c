"""Reference paths: terminal conditions that follow the road (issue 24), tried as an attacker would.

- Every fixed band blocked somewhere beyond the horizon, but a path exists: refused with the
  fixed terminal sets only, accepted with paths, and safe against adversarial drivers and vertex
  disturbances, also when the solver goes silent (the candidate then follows the path).
- No path at all: refused, the error names the step, checked against an independent solver.
- A slalom whose gates alternate faster than the steering can follow: refused, named.
- The path itself: exact dynamics in floating point, inside every constraint, dropped when the
  preview changes.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from rsca_gym import SafetyWrapper
from rsca_gym.agents import AdversarialDriver, RandomDriver
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import lane_corridors
from rsca_gym.design import design_rsca
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.model import lateral_error_model
from rsca_gym.obstacles import Obstacle
from rsca_gym.reference_path import PATH, PathProblem, blocked_step, path_shape
from rsca_gym.rsca import RSCA, InfeasibleStartError
from rsca_gym.scenarios import FAMILIES, Scenario, slalom_scenarios

from .test_unconditional import _attacked_episode, _Sleeper

C = LaneConstraints()
LEVELS = (1e-2, 1e-3, 1e-4)


def _slalom(reach: float, spacing: float, speed: float = 12.0, level: float = 1e-2, gates: int = 4) -> Scenario:
    """Gates from alternating road edges reaching ``reach`` m across (the road is 16 m wide)."""
    obs, s, side = [], 50.0, 1.0
    for _ in range(gates):
        obs.append(Obstacle(s, 3.0, 8.0 - reach, 8.0) if side > 0 else Obstacle(s, 3.0, -8.0, -8.0 + reach))
        s, side = s + spacing, -side
    return Scenario(speed=speed, disturbance_bound=level, obstacles=tuple(obs))


def _design_and_corridors(sc: Scenario):
    """The continuous-time design at 12 m/s, 1e-2 and the tube-wide corridors of ``sc`` (the env's)."""
    design = design_rsca(lateral_error_model(12.0), 1e-2, between=(0,))
    steps = int(np.ceil(sc.length / 1.2)) + 1
    zb = design.Z_box
    alts = lane_corridors(C, 0.1, 12.0, steps, sc.obstacles, min_width=zb.ub[0] - zb.lb[0], continuous=True)
    return design, alts


def _episode(env, driver, seed: int, sc) -> dict:
    obs, _ = env.reset(seed=seed, options={"scenario": sc})
    out = {"violations": 0, "failures": 0, "detections": 0, "path_plans": 0, "steps": 0}
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(driver.predict(obs)[0])
        sh = info["shield"]
        out["violations"] += bool(info["constraint_violation"])
        out["failures"] += sh["controller_failure"]
        out["detections"] += sh["detection"]
        out["path_plans"] += env.last_decision.terminal == PATH
        out["steps"] += 1
        done = term or trunc
    return out


def _env(sc, handback="certified", paths="auto"):
    return SafetyWrapper(
        LaneKeepingEnv(sc, disturbance_mode="vertex", terminate_on_violation=False),
        handback=handback,
        filter_options={"reference_paths": paths},
    )


@pytest.mark.parametrize("level", LEVELS)
def test_every_band_blocked_beyond_the_horizon_but_a_path_exists_is_accepted_and_safe(level):
    sc = _slalom(reach=10.0, spacing=30.0, level=level)  # every fixed band is blocked by some gate
    with pytest.raises(InfeasibleStartError, match="no terminal set is admissible"):
        _env(sc, paths="never").reset(seed=0, options={"scenario": sc})
    rng = np.random.default_rng(int(level * 1e6))
    for handback in ("never", "certified"):
        env = _env(sc, handback)
        drivers = [
            AdversarialDriver(+1),
            AdversarialDriver(-1),
            RandomDriver(seed=int(rng.integers(1000)), bang_bang=True),
            _Sleeper(int(rng.integers(5, 60)), float(rng.choice([-1.0, 1.0]))),
        ]
        for driver in drivers:
            r = _episode(env, driver, int(rng.integers(1000)), sc)
            assert r["violations"] == 0 and r["failures"] == 0, (level, handback, driver, r)
            assert r["detections"] > 0 and r["path_plans"] > 0, r  # the shield acted, on paths


@pytest.mark.parametrize("kind", ["timeout", "raise"])
def test_a_silent_solver_follows_the_path_safely_to_the_end(kind):
    """The solver goes silent at a random step of a slalom no fixed band can serve: the candidate
    follows the reference path for the rest of the episode, every step verified."""
    rng = np.random.default_rng(5)
    episodes = after = 0
    for level in LEVELS:
        sc = _slalom(reach=10.0, spacing=35.0, level=level)
        for driver in (AdversarialDriver(+1), RandomDriver(seed=3, bang_bang=True), _Sleeper(20, -1.0)):
            arm_at = int(rng.integers(0, 30))
            out = _attacked_episode(sc, kind, driver, arm_at, seed=int(rng.integers(1000)))
            assert out, "the slalom must be accepted"
            assert out["violations"] == 0 and out["failures"] == 0, (level, kind, out)
            episodes += 1
            after += out["steps"] - arm_at
    assert episodes == 9 and after > 1000  # long stretches driven by the path alone (N = 30)


def _path_oracle_feasible(prob: PathProblem, T: int) -> bool:
    """An independent check (CVXPY + Clarabel, no margins) that a path exists over steps 0..T-1."""
    cp = pytest.importorskip("cvxpy")
    A, B, E = prob.model.A, prob.model.B, prob.model.E
    n, m = B.shape
    r, v = cp.Variable((T, n)), cp.Variable((T, m))
    s = prob.shape
    lb, ub = np.maximum(prob.lb[:T] - s.lb, -1e6), np.minimum(prob.ub[:T] - s.ub, 1e6)
    cons = [r >= lb, r <= ub, v >= prob.u_lb - s.k_lb, v <= prob.u_ub - s.k_ub]
    cons += [r[1:] == r[:-1] @ A.T + v[:-1] @ B.T + prob.psi[: T - 1] @ E.T]
    rows = prob.between_rows(0.0)
    if rows is not None:
        Cx, Cu, lo, hi = rows
        y = r @ Cx.T + v @ Cu.T
        cons += [y >= np.maximum(lo[:T], -1e6), y <= np.minimum(hi[:T], 1e6)]
    p = cp.Problem(cp.Minimize(0), cons)
    p.solve(solver="CLARABEL")
    return p.status in ("optimal", "optimal_inaccurate")


def test_no_path_at_all_is_refused_naming_the_step_an_oracle_confirms():
    sc = _slalom(reach=13.0, spacing=20.0)  # 3 m gaps 20 m apart at 12 m/s: the tube cannot follow
    with pytest.raises(
        InfeasibleStartError, match=r"no safe path exists for the tube: it is blocked at step (\d+)"
    ) as e:
        _env(sc).reset(seed=0, options={"scenario": sc})
    step = int(str(e.value).split("blocked at step ")[1].split()[0])
    assert re.search(rf"at step {step}: s = [\d.]+ m: obstacle \d \(e_y in \[", str(e.value)), str(e.value)
    # rebuild the same problem and confirm the step with Clarabel: a path over 0..step-1 exists,
    # none over 0..step
    design, alts = _design_and_corridors(sc)
    f = RSCA(design)
    f._bind(alts)
    a = f._alts[0]
    U = design.U_supervisor
    chk = f._between
    shape = path_shape(design)
    prob = PathProblem(
        design.model,
        design.K,
        design.Q,
        design.R,
        shape,
        a.tight_lb,
        a.tight_ub,
        U.lb,
        U.ub,
        f._psi,
        (chk, a.between_lb, a.between_ub),
    )
    assert blocked_step(prob) == step
    assert _path_oracle_feasible(prob, step) and not _path_oracle_feasible(prob, step + 1)


def test_a_slalom_faster_than_the_steering_can_follow_is_refused_named():
    sc = _slalom(reach=10.0, spacing=20.0, speed=20.0)  # gates 20 m apart at 20 m/s: 1 s per side
    with pytest.raises(InfeasibleStartError, match=r"no safe path exists for the tube: it is blocked at step \d+"):
        _env(sc).reset(seed=0, options={"scenario": sc})
    sc_slow = _slalom(reach=10.0, spacing=20.0, speed=5.0)  # the same gates at 5 m/s can be driven
    env = _env(sc_slow)
    r = _episode(env, AdversarialDriver(+1), 0, sc_slow)
    assert r["violations"] == 0 and r["failures"] == 0


def test_the_path_is_exact_in_floating_point_and_inside_every_constraint():
    sc = slalom_scenarios(3, seed=4)[0]
    design = design_rsca(lateral_error_model(sc.speed), sc.disturbance_bound, between=(0,))
    f = RSCA(design, reference_paths="always")
    steps = int(np.ceil(sc.length / (sc.speed * 0.1))) + 1
    zb = design.Z_box
    alts = lane_corridors(C, 0.1, sc.speed, steps, sc.obstacles, min_width=zb.ub[0] - zb.lb[0], continuous=True)
    f.reset(np.zeros(4), alts)
    assert f._paths, "no path planned"
    A, B, E, K = design.model.A, design.model.B, design.model.E, design.K
    shape = path_shape(design)
    for label, p in f._paths.items():
        a = f._alts[f._by_label[label]]
        # the candidate's tail recomputes these exactly: the stored path is its own rollout
        for t in range(p.r.shape[0] - 1):
            assert np.array_equal(p.r[t + 1], A @ p.r[t] + B @ p.v[t] + E @ f._psi[t])
        # r_t ⊕ Ω inside X_t ⊖ Z (room included) and v_t ⊕ KΩ inside U ⊖ KZ ⊖ KD, by support values
        for t in range(p.r.shape[0]):
            hi = p.r[t] + shape.Omega.support(np.eye(4))
            lo = p.r[t] - shape.Omega.support(-np.eye(4))
            assert np.all(hi <= a.tight_ub[t] + 1e-12) and np.all(lo >= a.tight_lb[t] - 1e-12), t
        kq = shape.Omega.support(np.vstack([K, -K]))
        assert np.all(p.v + kq[0] <= design.U_supervisor.ub + 1e-12)
        assert np.all(p.v - kq[1] >= design.U_supervisor.lb - 1e-12)
        # Ω is invariant under A_K (checked by its own LPs, not by the code that made it)
        AK = A + B @ K
        assert np.all(shape.Omega.support(shape.Omega.H @ AK) <= shape.Omega.h + 1e-9)


def test_a_changed_preview_drops_the_paths_and_their_plans():
    sc = _slalom(reach=10.0, spacing=30.0)
    design, alts = _design_and_corridors(sc)
    f = RSCA(design)
    x = np.zeros(4)
    f.reset(x, alts)
    assert PATH in f._alts[0].terminals
    dec = f.certify(x, np.zeros(1), 0)
    assert dec.terminal == PATH
    # the same corridors under another preview (a re-anchored road): the path no longer holds
    bent = tuple(type(a)(a.lb, a.ub, a.psi + 1e-3, a.terminal, a.label, a.between) for a in alts)
    dec = f.certify(x, np.zeros(1), 1, bent)
    assert not f._paths and PATH not in f._alts[0].terminals
    assert not (dec.candidate and dec.terminal == PATH)  # never follows a dropped path


def _family_campaign(name: str, n: int, seed: int) -> dict:
    """Every scenario of a family under adversarial drivers and vertex disturbances; refusals counted."""
    out = {"episodes": 0, "refused": 0, "violations": 0, "failures": 0, "path_plans": 0}
    for i, sc in enumerate(FAMILIES[name](n, seed=seed)):
        env = _env(sc, handback="certified" if i % 2 else "never")
        driver = AdversarialDriver(1 if i % 2 else -1) if i % 3 else RandomDriver(seed=i, bang_bang=True)
        try:
            r = _episode(env, driver, seed + i, sc)
        except InfeasibleStartError:
            out["refused"] += 1
            continue
        out["episodes"] += 1
        for key in ("violations", "failures", "path_plans"):
            out[key] += r[key]
    return out


@pytest.mark.parametrize("name", ["slalom", "gap", "dense", "boxed-in"])
def test_the_new_families_are_accepted_and_safe(name):
    t = _family_campaign(name, 6, seed=31)
    print(f"{name}: {t}")
    assert t["violations"] == 0 and t["failures"] == 0, t
    assert t["refused"] <= 1 and t["episodes"] >= 5, t  # ~0-5 % refused at 300 (bench_refusals.py)
    if name in ("slalom", "gap"):
        assert t["path_plans"] > 0, t  # only paths can serve them


@pytest.mark.slow
@pytest.mark.parametrize("name", ["slalom", "gap", "dense", "boxed-in"])
def test_the_new_families_long_campaign(name):
    t = _family_campaign(name, 300, seed=77)
    print(f"{name}: {t}, refusal rate {100 * t['refused'] / 300:.1f}%")
    assert t["violations"] == 0 and t["failures"] == 0, t
    assert t["refused"] <= 0.2 * 300 / 3, t  # at most 20 % of one level's 100 (the bound per level)


def test_a_path_solver_answer_that_breaks_a_constraint_is_never_used(monkeypatch):
    """The QP's answer is rolled out and verified: a solver that returns a path 0.3 m off inside
    one step's corridor (or with a NaN) gives no path, never a path that leaves the corridor."""
    import rsca_gym.reference_path as rp

    sc = _slalom(reach=10.0, spacing=30.0)
    design, alts = _design_and_corridors(sc)
    honest = rp._solve
    for bad in ("offset", "nan", "input bound"):

        def lying(prob, T, rows_at, bad=bad):
            got = honest(prob, T, rows_at)
            if got is None:
                return None
            r, v = got[0].copy(), got[1].copy()
            t = int(np.argmin(prob.ub[:T, 0] - r[:, 0]))  # the tightest step: push it over the edge
            if bad == "offset":
                v[max(t - 1, 0)] += 0.3  # one wrong input: the rollout carries it on
            elif bad == "nan":
                v[t] = np.nan
            else:  # one input 1 mrad past its bound where the path is central (the rows between samples hold)
                t = int(np.argmax(np.minimum(r[:, 0] - prob.lb[:T, 0], prob.ub[:T, 0] - r[:, 0])))
                v[t] = prob.bounds(0.0)[3] + 1e-3
            return r, v

        monkeypatch.setattr(rp, "_solve", lying)
        f = RSCA(design)
        with pytest.raises(InfeasibleStartError):
            f.reset(np.zeros(4), alts)
        assert not f._paths
    monkeypatch.setattr(rp, "_solve", honest)
    f = RSCA(design)
    f.reset(np.zeros(4), alts)  # the honest solver: accepted on its path
    assert f._paths


def test_a_path_answer_with_tiny_input_errors_is_rolled_out_back_onto_it(monkeypatch):
    """Inputs off by 1e-8 (inside HiGHS's 1e-7 tolerance): the rollout's feedback keeps the
    path on the answer (within its margin), where an open-loop rollout would drift out of it."""
    import rsca_gym.reference_path as rp

    sc = _slalom(reach=10.0, spacing=30.0)
    design, alts = _design_and_corridors(sc)
    honest = rp._solve
    rng = np.random.default_rng(0)

    def noisy(prob, T, rows_at):
        got = honest(prob, T, rows_at)
        return None if got is None else (got[0], got[1] + 1e-8 * rng.choice([-1.0, 1.0], size=got[1].shape))

    monkeypatch.setattr(rp, "_solve", noisy)
    f = RSCA(design)
    f.reset(np.zeros(4), alts)
    assert f._paths


def test_the_rollout_stays_within_half_the_path_margin_of_a_slightly_wrong_answer():
    """What the margins rely on: inputs off by 1e-8 move the rolled-out path by far less than
    ``PATH_MARGIN`` (the feedback ``K (r_t - r*_t)`` stops the drift an open loop would pile up)."""
    import rsca_gym.reference_path as rp

    sc = _slalom(reach=10.0, spacing=30.0)
    design, alts = _design_and_corridors(sc)
    f = RSCA(design)
    f._bind(alts)
    a, U = f._alts[0], design.U_supervisor
    prob = PathProblem(
        design.model, design.K, design.Q, design.R, path_shape(design), a.tight_lb, a.tight_ub, U.lb, U.ub, f._psi
    )
    r_star, v_star = rp._solve(prob, prob.lb.shape[0], np.zeros(0, dtype=int))
    noise = 1e-8 * np.random.default_rng(1).choice([-1.0, 1.0], size=v_star.shape)
    r, _ = rp._rollout(prob, r_star, v_star + noise)
    assert np.abs(r - r_star).max() < rp.PATH_MARGIN / 2
