"""Vector envs: does certifying N sub-envs of a ``DummyVecEnv`` with one call pay?

Part 1: sub-env steps per second of ``DummyVecEnv`` with N = 1, 4, 16 raw envs and N
RSCA-shielded envs (Pure Pursuit for all sub-envs in one batched ``predict``, the paper's
distribution, resets included), and the ratio shielded / raw in the same run.

Part 2 (what one batched call could save): the same vec-env steps are recorded as
(filter, x_k, u_o, k) per sub-env; then the per-env part of ``certify`` that can be stacked
across sub-envs (x̂ = A x + B u + E psi and the pre-check against X_{k+1} ⊖ D) is timed one env
at a time and stacked over the N envs, and the stacked x̂ are compared bit for bit with the
per-env ones. The QP solves (DAQP: one workspace per problem, no batch API) and their
verification cannot be stacked, so the stacked share bounds what a batched certify can win.

Run: ``python benchmarks/bench_vec.py`` (table) or ``--json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

from rsca_gym import SafetyWrapper
from rsca_gym.agents import PurePursuit
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.rsca import SafetyFilter
from rsca_gym.scenarios import PaperScenarioSampler

SPEEDS = (5.0, 8.0, 12.0, 16.0, 20.0)


def make_vec(n: int, shielded: bool, seed: int) -> DummyVecEnv:
    def factory():
        env = LaneKeepingEnv(scenario_sampler=PaperScenarioSampler(speeds=SPEEDS))
        return SafetyWrapper(env, filter="rsca") if shielded else env

    venv = DummyVecEnv([factory] * n)
    venv.seed(seed)
    return venv


def steps_per_s(venv: DummyVecEnv, sub_steps: int) -> float:
    """Sub-env steps per second over about ``sub_steps`` sub-env steps (auto-resets included)."""
    pp = PurePursuit()
    obs = venv.reset()
    for _ in range(50):  # warm-up (design cache, first bind)
        obs, *_ = venv.step(pp.predict(obs)[0])
    n_vec = max(1, sub_steps // venv.num_envs)
    t = time.perf_counter()
    for _ in range(n_vec):
        obs, *_ = venv.step(pp.predict(obs)[0])
    return n_vec * venv.num_envs / (time.perf_counter() - t)


def record_prechecks(n: int, vec_steps: int, seed: int) -> list[list[tuple]]:
    """Per vec step, the N sub-envs' (filter, x_k, u_o, k) as certify saw them."""
    venv = make_vec(n, True, seed)
    calls: list[tuple] = []
    original = SafetyFilter.certify

    def spy(self, x_k, u_o, k, constraints=None):
        dec = original(self, x_k, u_o, k, constraints)
        calls.append((self, np.array(x_k, dtype=float), np.array(u_o, dtype=float), k))
        return dec

    SafetyFilter.certify = spy
    try:
        pp = PurePursuit()
        obs = venv.reset()
        rows = []
        for _ in range(vec_steps):
            calls.clear()
            obs, *_ = venv.step(pp.predict(obs)[0])
            if len(calls) == n and all(c[0].mode == "operating" for c in calls):
                rows.append(list(calls))
    finally:
        SafetyFilter.certify = original
    venv.close()
    return rows


def stacked_precheck(group: list[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """x̂ of all N sub-envs in one stacked product, and the pre-check per (env, alternative)."""
    f0 = group[0][0]
    X = np.stack([g[1] for g in group])  # (N, n)
    U = np.stack([g[2] for g in group])  # (N, m)
    # each row as A @ x + B @ u, then + E psi (the per-env operation order)
    x_hat = np.einsum("ij,nj->ni", f0.A, X) + np.einsum("ij,nj->ni", f0.B, U)
    x_hat += np.stack([g[0]._Epsi[g[3]] for g in group])
    pre = [g[0]._pre_all[g[3] + 1] for g in group]  # (n_alt, 2, n) per env (different episodes)
    inside = [((p[:, 0] <= xh) & (xh <= p[:, 1])).all(axis=1) for p, xh in zip(pre, x_hat, strict=True)]
    return x_hat, np.array([bool(v.any()) for v in inside])


def time_prechecks(rows: list[list[tuple]]) -> dict:
    """Median µs per sub-env of the pre-check one env at a time vs stacked; bit-identity."""
    one, stacked, identical = [], [], True
    for group in rows:
        t = time.perf_counter()
        singles = [g[0]._precheck(g[1], g[2], g[3]) for g in group]
        one.append((time.perf_counter() - t) / len(group))
        t = time.perf_counter()
        x_hat, _ = stacked_precheck(group)
        stacked.append((time.perf_counter() - t) / len(group))
        identical &= all(s[0].tobytes() == x.tobytes() for s, x in zip(singles, x_hat, strict=True))
    return {
        "precheck_one_us": 1e6 * float(np.median(one)),
        "precheck_stacked_us": 1e6 * float(np.median(stacked)),
        "stacked_bit_identical": bool(identical),
        "groups": len(rows),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sub-steps", type=int, default=8000, help="sub-env steps timed per configuration")
    ap.add_argument("--n-envs", default="1,4,16", help="comma-separated vec-env sizes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    try:
        sizes = [int(s) for s in a.n_envs.split(",")]
        if any(s < 1 for s in sizes):
            raise ValueError
    except ValueError:
        ap.error(f"--n-envs must be comma-separated positive integers, got {a.n_envs!r}")
    out = {"machine": f"{platform.processor() or platform.machine()}, 1 core", "sizes": {}}
    for n in sizes:
        raw = steps_per_s(make_vec(n, False, a.seed), a.sub_steps)
        shielded = steps_per_s(make_vec(n, True, a.seed), a.sub_steps)
        pre = time_prechecks(record_prechecks(n, max(40, 2000 // n), a.seed))
        out["sizes"][str(n)] = {"raw_steps_per_s": raw, "rsca_steps_per_s": shielded, "ratio": shielded / raw, **pre}
    if a.json:
        print(json.dumps(out))
        return
    print(f"DummyVecEnv, Pure Pursuit, paper distribution ({out['machine']})")
    head = (
        "| N | raw sub-steps/s | rsca sub-steps/s | rsca/raw | pre-check µs/env one-by-one | stacked | bit-identical |"
    )
    print(head)
    print("|---:|---:|---:|---:|---:|---:|:---:|")
    for n, r in out["sizes"].items():
        print(
            f"| {n} | {r['raw_steps_per_s']:.0f} | {r['rsca_steps_per_s']:.0f} | {r['ratio']:.2f} | "
            f"{r['precheck_one_us']:.2f} | {r['precheck_stacked_us']:.2f} | {r['stacked_bit_identical']} |"
        )


if __name__ == "__main__":
    main()
