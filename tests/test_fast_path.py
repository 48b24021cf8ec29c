"""The fast path changes no decision (issues 16 and 29): the filters' hot path (stacked schedules,
plain-float pre-check, cached pair orders, lazily computed terminal admissibility, preallocated QP
vectors, argmin verification, read-only preview views, and the checks compiled by numba:
``rsca_gym/_kernels.py``) against a plain path written the obvious way in numpy, step by step on
the same trajectories: every Decision must be identical to the bit.

The plain path is the textbook version of each piece: one alternative at a time with padded
schedules and per-step ``np.all`` tests, x̂ as ``A x + B u + E psi``, pair orders rebuilt at every
call, admissibility of every terminal set computed eagerly step by step, QP vectors concatenated
afresh and verified with ``min``. Both share the arithmetic that is not a fast path (the same
products with the same matrices), so any difference is a fast path that changed a result.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rsca_gym import fast
from rsca_gym.adapters.lane_keeping import LaneKeepingAdapter
from rsca_gym.agents import PurePursuit
from rsca_gym.alternatives import ADMISSIBLE_TOL, BoundAlternative
from rsca_gym.corridors import BlockedRoadError
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.mpc import ARITHMETIC_MARGIN, SOLVER_MARGIN, CondensedMPC, MPCSolution
from rsca_gym.qp import INF
from rsca_gym.reference_path import PATH
from rsca_gym.rsca import RSCAFilter, SafetyFilter, SCAFilter
from rsca_gym.scenarios import PaperScenarioSampler, Scenario
from rsca_gym.schedule import InfeasibleStartError, as_alternatives


class PlainMPC(CondensedMPC):
    """``solve`` with fresh arrays for every vector and ``min`` for the verification."""

    def solve(self, x_init, stage_lb, stage_ub, psi, *, shrunk=False, terminal_shift=None):
        n = self.n
        p_vec = np.concatenate([x_init, psi.reshape(-1)])
        mp = self._M @ p_vec
        nr = self._nb_rows
        off_rows, f = mp[:nr], mp[nr:]
        st = self._stage_slice
        lb_raw, ub_raw = self._lb_raw.copy(), self._ub_raw.copy()
        lb_raw[st] = stage_lb.reshape(-1)
        ub_raw[st] = stage_ub.reshape(-1)
        if not shrunk:
            lb_raw[st] += self.margin
            ub_raw[st] -= self.margin
        if terminal_shift is not None:
            ub_raw[self._term_slice] = self._h_term + self._HT @ terminal_shift
        lo, up = lb_raw - off_rows, ub_raw - off_rows
        res = self.backend.solve(f, lo, up)
        if res.status != "optimal":
            return MPCSolution(res.status, res.solve_time_s)
        z = np.array(res.z, dtype=float)
        Gz = z @ self._G_extT
        if not min((Gz - lo).min(), (up - Gz).min()) >= self._slack_min:
            return MPCSolution("unverified", res.solve_time_s)
        z.setflags(write=False)
        return MPCSolution("optimal", res.solve_time_s, z, self, x_init.copy(), p_vec[n:].copy())


class PlainPath:
    """Mixed into a filter class: the same filter with every hot-path piece written plainly."""

    _mpc_class = PlainMPC

    def _bind(self, schedule, start=0, alts=None):
        alts = as_alternatives(schedule) if alts is None else alts
        d, pad = self.design, self.N + 2
        prepared, pre = [], []
        for a in alts:
            allowed = a.terminals
            if self._with_terminal:
                names = tuple(t for t in self.terminal_names if allowed is None or t in allowed)
            else:
                names = (None,)
            p = a.padded(pad)
            raw_lb, raw_ub = np.clip(p.lb, -INF, INF), np.clip(p.ub, -INF, INF)
            between = self._between_bounds((a,), raw_lb, raw_ub)  # shared: continuous-time bounds
            if self.robust:
                tl, tu = raw_lb - d.Z_box.lb, raw_ub - d.Z_box.ub
                pre_lb, pre_ub = raw_lb - d.D.lb, raw_ub - d.D.ub
            else:
                tl, tu = raw_lb, raw_ub
                pre_lb, pre_ub = raw_lb, raw_ub
            if between is not None:
                self._make_room(tl, tu)
            t_min = {}
            for name in names:
                if name is None:
                    t_min[name] = 0
                    continue
                blb, bub = self._boxes[name]
                ok = np.all(blb >= tl - ADMISSIBLE_TOL, axis=1) & np.all(bub <= tu + ADMISSIBLE_TOL, axis=1)
                bad = np.flatnonzero(~ok)
                t_min[name] = 0 if bad.size == 0 else (math.inf if bad[-1] == ok.size - 1 else int(bad[-1]) + 1)
            empty = np.flatnonzero(np.any(tl[start:] > tu[start:], axis=1))
            prepared.append(
                BoundAlternative(
                    label=a.label,
                    terminals=names,
                    raw_lb=raw_lb,
                    raw_ub=raw_ub,
                    stage_lb=np.minimum(tl + SOLVER_MARGIN, INF),
                    stage_ub=np.maximum(tu - SOLVER_MARGIN, -INF),
                    tight_lb=tl,
                    tight_ub=tu,
                    t_min=t_min,
                    empty_at=None if empty.size == 0 else int(empty[0]) + start,
                    between_lb=None if between is None else between[0],
                    between_ub=None if between is None else between[1],
                )
            )
            pre.append((pre_lb + ARITHMETIC_MARGIN, pre_ub - ARITHMETIC_MARGIN))
        self._alts, self._plain_pre = prepared, pre
        self._by_label = {a.label: i for i, a in enumerate(prepared)}
        self._psi = alts[0].padded(pad).psi
        self._Epsi = self._psi @ self.E.T
        self._T = alts[0].T + pad
        self._source = schedule
        self.alternatives = alts
        self.schedule = alts[0]
        self._attach_paths()

    def _attach_paths(self):
        for label in [lb for lb, p in self._paths.items() if not np.array_equal(p.psi, self._psi)]:
            del self._paths[label]
        for a in self._alts:
            if a.label in self._paths and a.empty_at is None and PATH not in a.terminals:
                a.terminals = (*a.terminals, PATH)
                a.t_min[PATH] = 0

    def _precheck(self, x_k, u_o, k):
        x_hat = self.A @ x_k + self.B @ u_o + self._Epsi[k]
        inside = [bool(np.all(x_hat >= lb[k + 1]) and np.all(x_hat <= ub[k + 1])) for lb, ub in self._plain_pre]
        if self._between is not None:
            for i, a in enumerate(self._alts):
                ok = self._between.step_ok(x_k, u_o, self._psi[k], a.between_lb[k], a.between_ub[k])
                inside[i] = inside[i] and ok
        return x_hat, inside

    def _combos(self, first, only=None):
        seen, order = set(), []
        for label, term in [c for c in (first, *(only or ())) if c is not None]:
            i = self._by_label.get(label)
            if i is not None and term in self._alts[i].t_min and (i, term) not in seen:
                seen.add((i, term))
                order.append((i, term))
        if only is None:
            for i, a in enumerate(self._alts):
                for term in a.terminals:
                    if (i, term) not in seen:
                        seen.add((i, term))
                        order.append((i, term))
        return [(i, t) for i, t in order if self._alts[i].empty_at is None]


def _same(a, b) -> bool:
    """Bit-identical arrays (or both None)."""
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and a.tobytes() == b.tobytes()


FIELDS = (
    "mode",
    "detection",
    "feasible",
    "solver_status",
    "clipped",
    "controller_failure",
    "plan_role",
    "plan_step",
    "terminal",
    "corridor",
    "qp_solves",
)


def _compare(quick, plain, where: str) -> None:
    for name in FIELDS:
        assert getattr(quick, name) == getattr(plain, name), (
            f"{where}: {name} {getattr(quick, name)!r} != {getattr(plain, name)!r}"
        )
    assert _same(quick.u_operating, plain.u_operating), where
    assert _same(quick.u_applied, plain.u_applied), f"{where}: u_applied {quick.u_applied!r} != {plain.u_applied!r}"
    za = None if quick.solution is None else quick.solution.z
    zb = None if plain.solution is None else plain.solution.z
    assert _same(za, zb), f"{where}: plans differ"
    if za is not None:
        assert _same(quick.plan, plain.plan), f"{where}: plan states differ"


class BangBang:
    """Full lock, switching side at random (seeded): detections, Controller mode, hand-backs."""

    def __init__(self, seed: int) -> None:
        self.rng, self.side = np.random.default_rng(seed), 1.0

    def __call__(self, obs):
        if self.rng.random() < 0.1:
            self.side = -self.side
        return np.array([self.side], dtype=np.float32)


class CurvedRoads:
    """A paper sampler's scenarios on a random piecewise-constant curvature (the preview changes
    every episode and along it, so a stale padded preview would show); within the adapter's
    default curvature bound 2e-3 1/m."""

    def __init__(self, base) -> None:
        self.base = base

    def __call__(self, rng: np.random.Generator) -> Scenario:
        sc = self.base(rng)
        starts = np.sort(rng.uniform(0.0, sc.length, size=3))
        return replace(sc, curvature=tuple((float(s), float(rng.uniform(-1.9e-3, 1.9e-3))) for s in starts))


def _run(
    family: str, kind: str, driver: str, episodes: int, seed: int, curved: bool = False, **options
) -> tuple[int, int]:
    """Drive fast and plain filters in lockstep on the same env; return the decisions compared
    and how many of them were detections."""
    # one speed and level: one design, so the filters serve every episode (stale state would show)
    sampler = PaperScenarioSampler(family=family, level=1e-2, speeds=(12.0,))
    env = LaneKeepingEnv(scenario_sampler=CurvedRoads(sampler) if curved else sampler)
    adapter = LaneKeepingAdapter()
    cls = RSCAFilter if kind == "rsca" else SCAFilter
    opts = dict(options)
    if kind == "sca-x0":
        opts["controller_x0"] = "fixed"
    filters: dict[str, tuple[SafetyFilter, SafetyFilter]] = {}
    pp = PurePursuit()
    compared = detections = 0
    _run.paths = 0  # decisions whose plan ends on a reference path (issue 24)
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        adapter.on_reset(env, obs, {})
        try:
            shield = adapter.episode(env)
        except BlockedRoadError:
            continue
        key = shield.design.fingerprint
        if key not in filters:  # one pair per design, reused across episodes as the wrapper does
            quick = cls(shield.design, **opts)
            with fast.reference():  # the plain path's between-samples checks in numpy too
                plain = type(f"Plain{cls.__name__}", (PlainPath, cls), {})(shield.design, **opts)
            # the compiled checks really are on one side only (where numba is installed)
            assert plain._kernels is None and (quick._kernels is not None) == fast.enabled()
            filters[key] = (quick, plain)
        quick, plain = filters[key]
        x0 = adapter.state(env)
        errors = []
        for f in (quick, plain):
            try:
                f.reset(x0, shield.schedule)
                errors.append(None)
            except InfeasibleStartError as exc:
                errors.append(str(exc))
        assert errors[0] == errors[1], f"episode {ep}: reset differs: {errors}"
        if errors[0] is not None:
            continue
        if quick._between is not None:  # continuous time: the between-samples checks on their paths too
            assert plain._between._kernels is None and (quick._between._kernels is not None) == fast.enabled()
        drive = pp.predict if driver == "pure-pursuit" else (lambda o, b=BangBang(seed + ep): (b(o), None))
        done, k = False, 0
        while not done:
            u_o = adapter.to_input(np.asarray(drive(obs)[0], dtype=float))
            x_k = adapter.state(env)
            cons = adapter.schedule(env, k)
            a = quick.certify(x_k, u_o, k, cons)
            b = plain.certify(x_k, u_o, k, cons)
            _compare(a, b, f"{family}/{kind}/{driver} episode {ep} step {k}")
            compared += 1
            detections += bool(a.detection)
            _run.paths += a.terminal == PATH
            obs, _, term, trunc, _ = env.step(adapter.to_action(a.u_applied))
            done, k = term or trunc, k + 1
    return compared, detections


CASES = [(f, k) for f in ("paper", "multi", "traffic") for k in ("rsca", "sca", "sca-x0")]
CASES += [("slalom", "rsca"), ("boxed-in", "rsca")]  # the reference paths' families (the SCAs have none)


@pytest.mark.parametrize("family, kind", CASES)
def test_fast_and_plain_paths_decide_identically(family, kind):
    n, d = _run(family, kind, "pure-pursuit", episodes=4, seed=11)
    paths = _run.paths
    n2, d2 = _run(family, kind, "bang-bang", episodes=2, seed=23)
    # the comparison really ran, across episodes, detections and Controller steps included
    assert n + n2 > 200 and d + d2 > 0
    if kind == "rsca" and family in ("slalom", "boxed-in"):
        assert paths + _run.paths > 0  # plans did end on reference paths


@pytest.mark.parametrize("family", ["paper", "traffic"])
def test_fast_and_plain_paths_decide_identically_on_curved_roads(family):
    n, d = _run(family, "rsca", "pure-pursuit", episodes=4, seed=31, curved=True)
    n2, d2 = _run(family, "rsca", "bang-bang", episodes=2, seed=37, curved=True)
    assert n + n2 > 200 and d + d2 > 0


def test_fast_and_plain_paths_decide_identically_with_hand_back():
    n, d = _run("multi", "rsca", "bang-bang", episodes=4, seed=5, handback="certified")
    assert n > 200 and d > 0


def test_a_plain_path_difference_is_caught(monkeypatch):
    """The comparison is sharp: a fast path that differs by one ulp in x̂ is reported."""

    original = SafetyFilter._precheck

    def off_by_one_ulp(self, x_k, u_o, k):
        x_hat, inside = original(self, x_k, u_o, k)
        return np.nextafter(x_hat, np.inf), inside

    monkeypatch.setattr(SafetyFilter, "_precheck", off_by_one_ulp)
    with pytest.raises(AssertionError, match=r"plans differ|u_applied"):
        _run("paper", "rsca", "pure-pursuit", episodes=1, seed=11)


# ---------------------------------------------------------------- the compiled checks (issue 29)
def _kernels():
    pytest.importorskip("numba")
    k = fast.kernels()
    assert k is not None, "numba is installed but the compiled path is off (RSCA_GYM_FAST=0?)"
    return k


def _ref_step(C, x, u, psi, up, down, lo, hi):
    y = C @ np.concatenate([x, u, psi])
    return bool((y + up).max() <= hi and (y - down).min() >= lo)


def _ref_plan(C, x, u, psi, lo, hi, up, down, up0, down0):
    y = np.hstack([x, u, psi]) @ C.T
    top, bottom = y + up, y - down
    top[0], bottom[0] = y[0] + up0, y[0] - down0
    return bool(np.all(top.max(axis=1) <= hi) and np.all(bottom.min(axis=1) >= lo))


def test_compiled_checks_agree_with_numpy_on_boundary_riding_and_nan_inputs():
    """Each kernel against its numpy reference: small integers (every sum exact, so a value can sit
    exactly on its bound and both paths must agree there), one unit past the bound, and NaN."""
    k = _kernels()
    rng = np.random.default_rng(0)
    seen = {True: 0, False: 0}
    for trial in range(400):
        L, J, n = int(rng.integers(1, 6)), int(rng.integers(1, 5)), 4
        C = rng.integers(-3, 4, (J, n + 2)).astype(float)
        x = rng.integers(-3, 4, (L, n)).astype(float)
        u = rng.integers(-3, 4, (L, 1)).astype(float)
        psi = rng.integers(-3, 4, (L, 1)).astype(float)
        up, down, up0, down0 = (rng.integers(0, 3, J).astype(float) for _ in range(4))
        y = np.hstack([x, u, psi]) @ C.T
        hi = (y + np.where(np.arange(L)[:, None] == 0, up0, up)).max(axis=1)  # riding the bound
        lo = (y - np.where(np.arange(L)[:, None] == 0, down0, down)).min(axis=1)
        if trial % 3 == 1:  # one unit past it somewhere
            s = int(rng.integers(L))
            (hi if trial % 2 else lo)[s] += -1.0 if trial % 2 else 1.0
        if trial % 7 == 0:
            x[int(rng.integers(L)), int(rng.integers(n))] = np.nan
        want = _ref_plan(C, x, u, psi, lo, hi, up, down, up0, down0)
        assert k.plan_ok(C, x, u, psi, lo, hi, up, down, up0, down0) == want, trial
        seen[want] += 1
        want = _ref_step(C, x[0], u[0], psi[0], up0, down0, float(lo[0]), float(hi[0]))
        assert k.step_ok(C, x[0], u[0], psi[0], up0, down0, float(lo[0]), float(hi[0])) == want, trial
    assert seen[True] > 50 and seen[False] > 50  # both answers were exercised


def test_a_wrong_compiled_check_is_caught():
    """The comparison above is sharp: a plan check that forgets stage 0's wider tube (Z ⊕ D)
    disagrees with the reference on some input."""
    k = _kernels()
    rng = np.random.default_rng(1)
    disagree = 0
    for _ in range(200):
        C = rng.normal(size=(3, 6))
        x, u, psi = rng.normal(size=(4, 4)), rng.normal(size=(4, 1)), rng.normal(size=(4, 1))
        up, down = np.full(3, 0.1), np.full(3, 0.1)
        up0, down0 = np.full(3, 0.3), np.full(3, 0.3)
        y = np.hstack([x, u, psi]) @ C.T
        hi, lo = y.max(axis=1) + 0.2, y.min(axis=1) - 0.2
        disagree += k.plan_ok(C, x, u, psi, lo, hi, up, down, up, down) != _ref_plan(
            C, x, u, psi, lo, hi, up, down, up0, down0
        )
    assert disagree > 0


def test_filters_with_compiled_checks_copy_and_pickle():
    """A copy or a pickle looks the kernels up again where it is loaded: the same path in this
    process, the numpy path where it is switched off; decisions of the copies are identical."""
    import copy
    import pickle

    _kernels()
    sampler = PaperScenarioSampler(family="paper", level=1e-2, speeds=(12.0,))
    env = LaneKeepingEnv(scenario_sampler=sampler)
    adapter = LaneKeepingAdapter()
    obs, _ = env.reset(seed=3)
    adapter.on_reset(env, obs, {})
    shield = adapter.episode(env)
    f = RSCAFilter(shield.design)
    x0 = adapter.state(env)
    f.reset(x0, shield.schedule)
    g = copy.deepcopy(f)
    h = pickle.loads(pickle.dumps(f))
    with fast.reference():
        r = pickle.loads(pickle.dumps(f))
    assert g._kernels is not None and h._kernels is not None and r._kernels is None
    u = np.array([0.2])
    decs = [flt.certify(x0, u, 0) for flt in (f, g, h, r)]
    for d in decs[1:]:
        _compare(decs[0], d, "copy")


def test_compiled_bind_is_bit_identical_to_numpy():
    """``bind_bounds`` against the numpy operations of ``_bind`` with ``RSCA._tighten``: random
    bounds with ±INF (no bound), NaN, boxes that cross from some step on, with and without the
    room between samples: every array equal to the bit, the first blocked step equal."""
    k = _kernels()
    rng = np.random.default_rng(2)
    for trial in range(200):
        n_alt, T_pad, n = int(rng.integers(1, 4)), int(rng.integers(3, 40)), 4
        rl = rng.normal(-1.0, 1.0, (n_alt, T_pad, n))
        ru = rl + rng.uniform(-0.2, 2.0, (n_alt, T_pad, n))  # some boxes already crossed
        rl[rng.random(rl.shape) < 0.1], ru[rng.random(ru.shape) < 0.1] = -INF, INF
        if trial % 5 == 0:
            rl[0, int(rng.integers(T_pad)), int(rng.integers(n))] = np.nan
        z_lb, z_ub, d_lb, d_ub = (np.tile(rng.normal(0.0, 0.1, n), T_pad) for _ in range(4))
        c, room_down, room_up = (-1, 0.0, 0.0) if trial % 2 else (0, 0.03, 0.04)
        start = int(rng.integers(T_pad))
        flat_l, flat_u = rl.reshape(n_alt, -1), ru.reshape(n_alt, -1)
        got = k.bind_bounds(flat_l, flat_u, z_lb, z_ub, d_lb, d_ub, ARITHMETIC_MARGIN, SOLVER_MARGIN, INF,
                            c, room_down, room_up, start, n)  # fmt: skip
        tl = (flat_l - z_lb).reshape(n_alt, T_pad, n)
        tu = (flat_u - z_ub).reshape(n_alt, T_pad, n)
        pu, pl = flat_u - d_ub, flat_l - d_lb
        pu -= ARITHMETIC_MARGIN
        pl += ARITHMETIC_MARGIN
        if c >= 0:
            tl[..., c] += room_down
            tu[..., c] -= room_up
        pre = np.empty((T_pad, n_alt, 2, n))
        pre[:, :, 0] = pl.reshape(n_alt, T_pad, n).transpose(1, 0, 2)
        pre[:, :, 1] = pu.reshape(n_alt, T_pad, n).transpose(1, 0, 2)
        crossed = (tl[:, start:] > tu[:, start:]).reshape(n_alt, -1)
        first = np.where(crossed.any(axis=1), crossed.argmax(axis=1) // n + start, -1)
        want = (tl, tu, pre, np.minimum(tl + SOLVER_MARGIN, INF), np.maximum(tu - SOLVER_MARGIN, -INF))
        for name, a, b in zip(("tl", "tu", "pre", "stage_lb", "stage_ub"), got[:5], want, strict=True):
            assert a.shape == b.shape and a.tobytes() == b.tobytes(), f"trial {trial}: {name} differs"
        assert got[5].tolist() == first.tolist(), trial


def test_wrappers_keep_the_path_they_were_built_on():
    """A SafetyWrapper built inside ``fast.reference()`` builds every filter on the numpy path (also
    later, at resets outside it), one built outside on the compiled path; stepped in lockstep with
    the same actions, both apply the same inputs to the bit."""
    from rsca_gym import SafetyWrapper

    _kernels()
    sampler = PaperScenarioSampler(family="multi", level=1e-2, speeds=(12.0,))
    quick = SafetyWrapper(LaneKeepingEnv(scenario_sampler=sampler))
    with fast.reference():
        plain = SafetyWrapper(LaneKeepingEnv(scenario_sampler=sampler))
    steps = 0
    for ep in range(3):
        obs_q, _ = quick.reset(seed=ep)
        obs_p, _ = plain.reset(seed=ep)
        assert quick.filter._kernels is not None and quick.filter._between._kernels is not None
        assert plain.filter._kernels is None and plain.filter._between._kernels is None
        drive = BangBang(ep)
        done = False
        while not done:
            a = drive(obs_q)
            obs_q, _, term, trunc, iq = quick.step(a)
            obs_p, _, _, _, ip = plain.step(a)
            assert iq["shield"]["mode"] == ip["shield"]["mode"], (ep, steps)
            assert np.asarray(iq["shield"]["u_applied"]).tobytes() == np.asarray(ip["shield"]["u_applied"]).tobytes()
            assert obs_q.tobytes() == obs_p.tobytes()
            done, steps = term or trunc, steps + 1
    assert steps > 200


def test_compiled_envelopes_and_fail_safe_replay_are_bit_identical():
    """``_kernels.envelope_frames`` and ``failsafe_frames`` against their numpy references on speeds
    across both ends of the clip, crashed cars, the no-reversing floor, headings at both course
    bounds, and stops of every length; and the shield built on each path sends the same entries."""
    from rsca_gym.envelopes import CourseBound, FrameLimits, predict_envelope, refresh_envelope
    from rsca_gym.failsafe import EgoFrames, clear, failsafe_accelerations, stopping_brake

    k = _kernels()
    rng = np.random.default_rng(29)
    for trial in range(40):
        M = int(rng.integers(1, 30))
        lim = FrameLimits(float(rng.choice([1 / 15, 0.2])), float(rng.uniform(0, 8)), -40.0, 40.0)
        course = CourseBound(
            np.full(M, 19.63), np.full(M, math.cos(math.pi / 4)), rng.uniform(-1, math.cos(math.pi / 4), M)
        )
        x, v = rng.uniform(-1e4, 1e4, M), rng.choice([-45.0, -40.0, 0.0, 19.63, 40.0, 45.0], M) + rng.normal(0, 1, M)
        crashed, cc = rng.random(M) < 0.3, rng.uniform(-1, 1, M)
        floor = float(rng.choice([-math.inf, 0.0]))
        a = predict_envelope(x, v, 60, lim, course, crashed=crashed, course_cos=cc, speed_floor=floor)
        b = predict_envelope(x, v, 60, lim, course, crashed=crashed, course_cos=cc, speed_floor=floor, kernels=k)
        for name in ("x_lo", "x_hi", "v_lo", "v_hi"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (trial, name)
        x2, v2 = a.x_lo[:, 7], a.v_hi[:, 7]  # a refresh from the envelope's very edge
        ra, ba = refresh_envelope(a, x2, v2, 7, lim, course, crashed=crashed, course_cos=cc, speed_floor=floor)
        rb, bb = refresh_envelope(
            b, x2, v2, 7, lim, course, crashed=crashed, course_cos=cc, speed_floor=floor, kernels=k
        )
        assert np.array_equal(ba, bb) and all(np.array_equal(getattr(ra, n), getattr(rb, n)) for n in ("x_lo", "v_hi"))
        ego = EgoFrames(lim.dt, int(rng.choice([1, 3, 15])))
        for mapped in (None, (-5.0, 5.0)):
            brake = stopping_brake(float(rng.uniform(0.5, 5.0)), ego, mapped)
            v0, first = float(rng.uniform(-1, 45)), float(rng.uniform(-5, 5))
            r1 = failsafe_accelerations(3.0, v0, first, brake, ego, 400)
            r2 = failsafe_accelerations(3.0, v0, first, brake, ego, 400, k)
            assert np.array_equal(r1[0], r2[0]) and np.array_equal(r1[1], r2[1]) and r1[2:] == r2[2:]
            c1 = clear(3.0, v0, first, brake, ego, a, 5.385, 0)
            c2 = clear(3.0, v0, first, brake, ego, a, 5.385, 0, k)
            assert c1 == c2
