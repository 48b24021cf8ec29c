"""Plant one-line bugs in the shield's safety path, one at a time, and run the tests that should catch them.

    python scripts/mutants.py                 # every mutant, its relevant tests, a table at the end
    python scripts/mutants.py --only 3 7      # some of them (numbers as listed by --list)
    python scripts/mutants.py --list

Each mutant is a textual replacement that must match exactly once in its file (the script
refuses a mutant that no longer applies, so the list cannot rot silently). The file is restored
after every run, also on Ctrl-C. A mutant is *killed* when its tests fail, *survived* when they
pass; the survival rate is printed. Every survivor on the safety path needs a test or a written
reason (README, "Testing").
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


T = "tests/"
RACETRACK_PROOF = ("-k", "not shipped and not envelope", T + "test_racetrack_proof.py")  # not the certificates (stale)
MUTANTS = (
    # the six of issue 28
    Mutant(
        "refresh takes the fresh prediction without intersecting it",
        "rsca_gym/obstacles.py",
        "keep = ~breach[:, None]",
        "keep = np.zeros_like(breach[:, None])",
        (T + "test_planted_bugs.py", T + "test_traffic.py"),
    ),
    Mutant(
        "the ego's progress interval with lo and hi swapped",
        "rsca_gym/corridors.py",
        "on = (hi + half > occupancy.rear) & (lo - half < occupancy.front)",
        "on = (lo + half > occupancy.rear) & (hi - half < occupancy.front)",
        (T + "test_planted_bugs.py", T + "test_highway_racetrack.py"),
    ),
    Mutant(
        "the swept overlap with lo and hi swapped",
        "rsca_gym/corridors.py",
        "(hi[1:] + half > occupancy.rear[:, :-1]) & (lo[:-1] - half < occupancy.front[:, 1:])",
        "(lo[1:] + half > occupancy.rear[:, :-1]) & (hi[:-1] - half < occupancy.front[:, 1:])",
        (T + "test_planted_bugs.py",),
    ),
    Mutant(
        "the design cache does not compare content and checksum",
        "rsca_gym/design.py",
        'if meta.get("fingerprint") != design.fingerprint:',
        "if False:",
        (T + "test_planted_bugs.py", T + "test_design_cache.py"),
    ),
    Mutant(
        "verification accepts slack down to -(verify margin)",
        "rsca_gym/mpc.py",
        "self._slack_min = self.verify_margin - self.margin",
        "self._slack_min = -self.verify_margin - self.margin",
        (T + "test_planted_bugs.py", T + "test_margins.py", T + "test_hardening.py"),
    ),
    Mutant(
        "racetrack envelope scales the upper speed by 1/(1 + kappa off)",
        "rsca_gym/adapters/highway/racetrack_traffic.py",
        "f_hi = (1.0 + tol) / (1.0 - self.track.kappa_bound * off)",
        "f_hi = (1.0 + tol) / (1.0 + self.track.kappa_bound * off)",
        (T + "test_planted_bugs.py",),
    ),
    Mutant(
        "the env's moving-obstacle collision ignores the ego's rear half",
        "rsca_gym/envs/lane_keeping.py",
        "if self.s + half > rear and self.s - half < rear + o.length",
        "if self.s + half > rear and self.s < rear + o.length",
        (T + "test_planted_bugs.py", T + "test_env.py"),
    ),
    # unconditional safety (issue 22)
    Mutant(
        "the candidate's stored states are not re-verified",
        "rsca_gym/plan_book.py",
        "if t >= T_pad or not _inside(x_bar[i], alt.tight_lb[t], alt.tight_ub[t]):",
        "if t >= T_pad:",
        (T + "test_unconditional.py",),
    ),
    Mutant(
        "the candidate's terminal set is not checked for admissibility",
        "rsca_gym/plan_book.py",
        "    if alt.t_min[plan.terminal] > plan.base + L:",
        "    if False:",
        (T + "test_unconditional.py",),
    ),
    Mutant(
        "no candidate: the old fallback (plan for N-1 steps, then u = 0)",
        "rsca_gym/rsca.py",
        "return None if book is None else self._candidate(book, k)",
        "return None",
        (T + "test_unconditional.py",),
    ),
    Mutant(
        "the Controller starts from the reset plan's pair",
        "rsca_gym/safety_filter.py",
        "head = (book.corridor, book.terminal) if book is not None else self._last_sup",
        "head = (self._ctl_plan.corridor, self._ctl_plan.terminal) if self._ctl_plan else self._last_sup",
        (T + "test_unconditional.py",),
    ),
    Mutant(
        "a breach found by the refresh is not reported",
        "rsca_gym/wrappers.py",
        "self.adapter.assumption_breach(self.env, k + 1) or refresh_breach,",
        "self.adapter.assumption_breach(self.env, k + 1),",
        (T + "test_unconditional.py",),
    ),
    Mutant(
        "an exception after certification leaves the episode running",
        "rsca_gym/wrappers.py",
        "            self._running = False\n            self._broken",
        "            self._broken",
        (T + "test_unconditional.py", T + "test_monitor.py"),
    ),
    Mutant(
        "time-outs are not counted",
        "rsca_gym/wrappers.py",
        'ep["timeouts"] += dec.solver_status == "timeout"',
        'ep["timeouts"] += 0',
        (T + "test_unconditional.py",),
    ),
    Mutant(
        "a hand-built design is not verified",
        "rsca_gym/rsca.py",
        "        ensure_verified(design)  # every design",
        "        pass  # every design",
        (T + "test_unconditional.py",),
    ),
    Mutant(
        "a NaN curvature piece is accepted",
        "rsca_gym/scenarios.py",
        "if not (math.isfinite(s) and math.isfinite(k)):",
        "if False:",
        (T + "test_unconditional.py",),
    ),
    # continuous time (issue 22, item 4)
    Mutant(
        "obstacles are not swept over the step",
        "rsca_gym/corridors.py",
        "on = _overlaps(obstacles, occupancy, s_car if car_s is None else car_s, ts, car_length, swept=continuous)",
        "on = _overlaps(obstacles, occupancy, s_car if car_s is None else car_s, ts, car_length, swept=False)",
        (T + "test_between.py",),
    ),
    Mutant(
        "the agent's step is not checked between samples",
        "rsca_gym/safety_filter.py",
        "inside[i] = chk.step_ok(x_k, u_o, psi, a.between_lb[k], a.between_ub[k])",
        "inside[i] = True",
        (T + "test_between.py", T + "test_wrapper.py"),
    ),
    Mutant(
        "plans are not checked between samples",
        "rsca_gym/roles.py",
        "if sol.feasible and self._between is not None and not self._plan_between_ok(role, i, sol, k):",
        "if False:",
        (T + "test_between.py", T + "test_wrapper.py"),
    ),
    Mutant(
        "the remainder between instants is dropped",
        "rsca_gym/intersample.py",
        "up = support(V) + self.dfrac * max(float(D.ub[self.component]), 0.0) + self.remainder",
        "up = support(V) + self.dfrac * max(float(D.ub[self.component]), 0.0)",
        (T + "test_between.py",),
    ),
    Mutant(
        "the env does not check between samples",
        "rsca_gym/envs/lane_keeping.py",
        "viol = viol or self._between_depth > 0.0",
        "viol = viol",
        (T + "test_between.py",),
    ),
    Mutant(
        "the sample bounds are the rows, not the intersection of the two intervals",
        "rsca_gym/binding.py",
        "np.maximum(ilb[..., :-1], ilb[..., 1:], out=raw_lb[..., 1:, c])",
        "np.maximum(ilb[..., 1:], ilb[..., 1:], out=raw_lb[..., 1:, c])",
        (T + "test_between.py", T + "test_wrapper.py"),
    ),
    # older checks on the safety path
    Mutant(
        "the pre-check has no arithmetic margin",
        "rsca_gym/binding.py",
        "        pu -= ARITHMETIC_MARGIN\n",
        "        pu -= 0.0\n",
        (T + "test_hardening.py", T + "test_margins.py"),
    ),
    Mutant(
        "the occupancy margin widens the rear the wrong way",
        "rsca_gym/obstacles.py",
        "rear = (rears[:, None] + v_lo * dt[None, :] - pad).reshape(M, n_steps)",
        "rear = (rears[:, None] + v_lo * dt[None, :] + pad).reshape(M, n_steps)",
        (T + "test_traffic.py", T + "test_monitor.py"),
    ),
    # reference paths (issue 24)
    Mutant(
        "the path's between-sample rows ignore Ω",
        "rsca_gym/reference_path.py",
        "up = chk.up_z + self.shape.support(V) + margin",
        "up = chk.up_z + margin",
        (T + "test_reference_paths.py",),
    ),
    Mutant(
        "a changed preview keeps the paths",
        "rsca_gym/binding.py",
        "if p.psi is not self._psi]",
        "if False]",
        (T + "test_reference_paths.py",),
    ),
    Mutant(
        "the path's rollout without the feedback",
        "rsca_gym/reference_path.py",
        "v[t] = v_star[t] + K @ (r[t] - r_star[t])",
        "v[t] = v_star[t] + 0.0 * K @ (r[t] - r_star[t])",
        (T + "test_reference_paths.py",),
    ),
    Mutant(
        "the path's rollout is not checked against its boxes",
        "rsca_gym/reference_path.py",
        "return (r, v) if _in_boxes(prob, r, v) else None",
        "return (r, v)",
        (T + "test_reference_paths.py",),
    ),
    Mutant(
        "the candidate past a path's plan uses the fixed sets' law",
        "rsca_gym/plan_book.py",
        "if terminal == PATH:",
        "if False:",
        (T + "test_reference_paths.py",),
    ),
    # issue 30: the proven disturbance box (targeted tests: any edit of the proof's source also
    # makes the shipped certificate stale, which test_the_shipped_certificate_is_current reports)
    Mutant(
        "interval sin ignores a crest inside the interval",
        "rsca_gym/interval.py",
        "top = wide | (math.pi / 2 + _TWO_PI * k_top <= hi + _SLACK)",
        "top = wide",
        (T + "test_proven_box.py::test_interval_encloses_values_and_slopes",),
    ),
    Mutant(
        "the interval product rule drops a term",
        "rsca_gym/interval.py",
        "return Interval(lo, hi, _down(a_lo + b_lo), _up(a_hi + b_hi))",
        "return Interval(lo, hi, _down(b_lo), _up(b_hi))",
        (T + "test_proven_box.py::test_interval_encloses_values_and_slopes",),
    ),
    Mutant(
        "the mean-value form spans half the box",
        "rsca_gym/interval.py",
        "dlo, dhi = _down(lo - c), _up(hi - c)  # X - c, rounded outward",
        "dlo, dhi = 0.5 * _down(lo - c), 0.5 * _up(hi - c)",
        (
            T + "test_proven_box.py::test_bound_is_never_below_a_sampled_value",
            T + "test_proven_box.py::test_bound_on_functions_with_known_maxima",
        ),
    ),
    Mutant(
        "a box closes when one output is done",
        "rsca_gym/bound.py",
        "open_ = np.any(box_up > target, axis=1)",
        "open_ = np.all(box_up > target, axis=1)",
        (
            T + "test_proven_box.py::test_bound_on_functions_with_known_maxima",
            T + "test_proven_box.py::test_bound_is_never_below_a_sampled_value",
        ),
    ),
    Mutant(
        "the foot point's gradient drops its s0 term",
        "rsca_gym/adapters/highway/lane_keeping_physics.py",
        "parts = [(inv, qx), (inv * yp1, qy), (inv * g_s0, s0)]",
        "parts = [(inv, qx), (inv * yp1, qy)]",
        (T + "test_proven_box.py::test_the_foot_point_and_its_gradient_are_enclosed",),
    ),
    Mutant(
        "the foot point's polish on the lane is skipped",
        "rsca_gym/adapters/highway/lane_keeping.py",
        "_POLISH = 2  # Newton steps",
        "_POLISH = 0  # Newton steps",
        (T + "test_proven_box.py::test_the_residual_function_is_highway_envs_step",),
    ),
    # session 11: the Taylor models' range, the cut's choice, the proof's resume file
    Mutant(
        "a monotone variable is fixed at the wrong end of its range",
        "rsca_gym/taylor.py",
        "fixed = np.where(mono, np.sign(L1), fixed)",
        "fixed = np.where(mono, -np.sign(L1), fixed)",
        (T + "test_affine.py::test_the_polynomial_range_bound_holds_and_is_sharper",),
    ),
    Mutant(
        "every variable is fixed at an end, monotone or not",
        "rsca_gym/taylor.py",
        "mono = free & (np.abs(L1) - 2.0 * np.abs(Qf).sum(axis=1) > tol)",
        "mono = free & (np.abs(L1) >= 0.0)",
        (T + "test_affine.py::test_the_polynomial_range_bound_holds_and_is_sharper",),
    ),
    Mutant(
        "a concave variable's interior maximum halved",
        "rsca_gym/taylor.py",
        "g = np.where(concave, a * a / np.where(concave, -4.0 * d, 1.0), a + d)",
        "g = np.where(concave, a * a / np.where(concave, -8.0 * d, 1.0), a + d)",
        (T + "test_affine.py::test_the_polynomial_range_bound_holds_and_is_sharper",),
    ),
    Mutant(
        "the cut ignores the width a remainder owes",
        "rsca_gym/bound.py",
        "contrib = contrib + np.maximum(rest, 0.0)[:, :, None] * share[:, None, :]",
        "contrib = contrib + 0.0 * share[:, None, :]",
        (T + "test_affine.py::test_a_remainder_owed_to_a_variable_the_polynomial_does_not_name_gets_it_cut",),
    ),
    Mutant(
        "a resume record is taken without its checksum",
        "rsca_gym/proof_runs.py",
        'if hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest() != rec["sha256"]:',
        "if False:",
        (T + "test_proven_box.py::test_the_sliced_proof_resumes_from_intact_records_only",),
    ),
    # session 8: the followed plan's residual, footprints on curves, frames between instants
    Mutant(
        "the monitor ignores the residual against the followed plan's preview",
        "rsca_gym/monitor.py",
        "plan_off = rp is not None and self._outside(rp)",
        "plan_off = False",
        (T + "test_monitor.py",),
    ),
    Mutant(
        "a backup's nominal step lands on its own start",
        "rsca_gym/safety_filter.py",
        "nominal = (plan.x_bar[j], plan.u_bar[j], plan.x_bar[j + 1])",
        "nominal = (plan.x_bar[j], plan.u_bar[j], plan.x_bar[j])",
        (T + "test_monitor.py",),
    ),
    Mutant(
        "footprint lengths along s not scaled for curvature",
        "rsca_gym/adapters/highway/racetrack_traffic.py",
        "return 2.0 * (0.5 * math.hypot(length, width) / (1.0 - k * lateral) + tr.projection_jump(lateral))",
        "return 2.0 * (0.5 * math.hypot(length, width) + tr.projection_jump(lateral))",
        (T + "test_highway_racetrack.py",),
    ),
    Mutant(
        "the frame margin drops the frames' own bulge (the sagitta)",
        "rsca_gym/adapters/highway/racetrack.py",
        "return sag + bend + tr.projection_jump(e)",
        "return bend + tr.projection_jump(e)",
        (T + "test_highway_racetrack.py",),
    ),
    Mutant(
        "the ego's progress ignores the projection's jumps",
        "rsca_gym/adapters/highway/racetrack_traffic.py",
        "j = tr.projection_jump(e)  # the measured s against a smooth one, at the start and here",
        "j = 0.0",
        (T + "test_highway_racetrack.py",),
    ),
    # the racetrack's proof (issue 30's second half)
    Mutant(
        "the projection's candidates kept only where their conditions hold with a margin of 1 mm",
        "rsca_gym/adapters/highway/racetrack_physics.py",
        "_TOL = 1e-9  # m:",
        "_TOL = -1e-3  # m:",
        RACETRACK_PROOF,
    ),
    Mutant(
        "a pair's first segment dropped where it is not strictly nearer (ties go to it)",
        "rsca_gym/adapters/highway/racetrack_physics.py",
        "pair_hi[r, c0] &= ~(same & free1 & (gap_lo > _TOL))",
        "pair_hi[r, c0] &= ~(same & free1 & (gap_hi > _TOL))",
        RACETRACK_PROOF,
    ),
    Mutant(
        "the candidates' hull without the other candidates' distance from the mean",
        "rsca_gym/adapters/highway/racetrack_physics.py",
        "extra[rows] = np.maximum(extra[rows], np.maximum(np.abs(lo), np.abs(hi)))",
        "extra[rows] = np.maximum(extra[rows], 0.0 * np.abs(lo))",
        RACETRACK_PROOF,
    ),
    Mutant(
        "a fan's cell on the inside of its vertex instead of the outside",
        "rsca_gym/adapters/highway/racetrack_physics.py",
        "side = (-e_max, 0.0) if theta > 0 else (0.0, e_max)",
        "side = (0.0, e_max) if theta > 0 else (-e_max, 0.0)",
        RACETRACK_PROOF,
    ),
    Mutant(
        "the preview's third entry with the second pass's curvature (not heading_rates' first pass)",
        "rsca_gym/adapters/highway/racetrack_physics.py",
        "pos3 = pos2 + (v * ts) / (1.0 - self.kappa(pos2_first) * e_y)",
        "pos3 = pos2 + (v * ts) / (1.0 - self.kappa(pos2) * e_y)",
        RACETRACK_PROOF,
    ),
    # highway-v0's lateral shield (issue 26, steps 1-2)
    Mutant(
        "the proof's accelerations only half of those that keep a start in the band below its top",
        "rsca_gym/adapters/highway/highway_v0_proof.py",
        "(self.a_env, (top / T, -1.0 / T))",
        "(self.a_env, (top / (2.0 * T), -1.0 / (2.0 * T)))",
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "the proof's frames keep the speed of the step's start",
        "rsca_gym/adapters/highway/highway_v0_proof.py",
        "            v = v + a * self.dt\n",
        "            v = v + 0.0 * a * self.dt\n",
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "the frame margin dropped (e_y checked at the policy instants only)",
        "rsca_gym/adapters/highway/highway_v0.py",
        "return S * S * math.sin(self.slip_cap(env, band, centre)) / (2.0 * L)",
        "return 0.0 * S * S * math.sin(self.slip_cap(env, band, centre)) / (2.0 * L)",
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "the speed band checked a metre per second wide",
        "rsca_gym/adapters/highway/highway_v0.py",
        "            if not v_lo <= s <= v_hi:",
        "            if not v_lo - 1.0 <= s <= v_hi + 1.0:",
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "the wrapper trusts finalize_action with the certified input",
        "rsca_gym/wrappers.py",
        "if not np.array_equal(self.adapter.to_input(applied), u_sent):",
        "if False and not np.array_equal(self.adapter.to_input(applied), u_sent):",
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "an env with traffic accepted though traffic='refuse'",
        "rsca_gym/adapters/highway/highway_v0.py",
        '        if others and self.traffic == "refuse":\n',
        '        if others > 1000 and self.traffic == "refuse":\n',
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "a design switch (or a restart) committed whether or not the new filter's Supervisor certified the input",
        "rsca_gym/guarding.py",
        '        if dec.mode != "operating":\n            if not (controller',
        "        if False:\n            if not (controller",
        (T + "test_highway_v0.py", T + "test_highway_v0_traffic.py"),
    ),
    Mutant(
        "the next band proposed though the speed is not in it",
        "rsca_gym/adapters/highway/highway_v0.py",
        "c + band <= self.speeds[1] and c - band <= v <= c + band\n",
        "c + band <= self.speeds[1]\n",
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "the proof's domain cut at half the heading cap (steps the shield takes left out of the proof)",
        "rsca_gym/adapters/highway/highway_v0_proof.py",
        "(-self.b, (-self.h / b1, -a11 / b1)), (self.b, (self.h / b1, -a11 / b1))",
        "(-self.b, (-0.5 * self.h / b1, -a11 / b1)), (self.b, (0.5 * self.h / b1, -a11 / b1))",
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "a band switch though the speed left the band in force behind the shield's back",
        "rsca_gym/adapters/highway/highway_v0.py",
        "if not step or not lo <= v <= hi:",
        "if not step:",
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "a state moved between two steps not reported",
        "rsca_gym/wrappers.py",
        "state_gap = self._x_last is not None and not np.array_equal(x_k, self._x_last)",
        "state_gap = False",
        (T + "test_monitor.py", T + "test_highway_v0.py"),
    ),
    Mutant(
        "the proof's last cell along e_psi and v_0 dropped (a gap in the domain)",
        "rsca_gym/adapters/highway/highway_v0_proof.py",
        "for x0, x1 in itertools.pairwise(cuts) if len(cuts) > 1 else [(x_lo, x_hi)]:",
        "for x0, x1 in itertools.pairwise(cuts[:-1]) if len(cuts) > 2 else [(x_lo, x_hi)]:",
        (T + "test_highway_v0.py",),
    ),
    Mutant(
        "IDM cars' acceleration bound 10 % below highway-env's ACC_MAX",
        "rsca_gym/adapters/highway/idm_envelope.py",
        "max(float(v.ACC_MAX) for v in vehicles),",
        "0.9 * max(float(v.ACC_MAX) for v in vehicles),",
        (T + "test_idm_envelope.py",),
    ),
    Mutant(
        "IDM cars' fast course bound 5 % below pi/4",
        "rsca_gym/adapters/highway/idm_envelope.py",
        "quick = math.cos(math.pi / 4 + ANGLE_MARGIN)",
        "quick = math.cos(0.95 * math.pi / 4)",
        (T + "test_idm_envelope.py",),
    ),
    Mutant(
        "IDM cars' slow course bound without 5 % of the largest slip",
        "rsca_gym/adapters/highway/idm_envelope.py",
        "slow = math.cos(min(th + beta_max + ANGLE_MARGIN, math.pi))",
        "slow = math.cos(min(th + 0.95 * beta_max, math.pi))",
        (T + "test_idm_envelope.py",),
    ),
    Mutant(
        "the envelope's speed image without the clip's second piece",
        "rsca_gym/envelopes.py",
        "hi_next = np.maximum(up(hi), np.where(lo <= vmax, up(np.minimum(hi, vmax)), -np.inf))",
        "hi_next = up(hi)",
        (T + "test_envelopes.py",),
    ),
    Mutant(
        "the envelope refreshed without the intersection",
        "rsca_gym/envelopes.py",
        "new[:, :common] = np.where(keep, pick(new[:, :common], old), new[:, :common])",
        "new[:, :common] = new[:, :common]",
        (T + "test_envelopes.py",),
    ),
    Mutant(
        "a switch between designs that cannot start reported as possible",
        "rsca_gym/switching.py",
        "                failures.append((name, v))",
        "                pass",
        (T + "test_switching.py",),
    ),
    Mutant(
        "the terminal law's wait computed without the disturbance",
        "rsca_gym/switching.py",
        "        spread += W.support(C)",
        "        spread += 0.0 * W.support(C)",
        (T + "test_switching.py",),
    ),
    # fail-safe following (issue 26, step 5)
    Mutant(
        "the fail-safe's gap without the collision test's speed term",
        "rsca_gym/failsafe.py",
        "np.maximum(np.abs(vs[1:]), s_abs) * ego.dt",
        "np.maximum(np.abs(vs[1:]), s_abs) * 0.0",
        (T + "test_failsafe.py",),
    ),
    Mutant(
        "the ego's progress bound 2 % short",
        "rsca_gym/failsafe.py",
        "        x = x + abs(v) * dt\n        v = v + a * dt\n",
        "        x = x + abs(v) * dt * 0.98\n        v = v + a * dt\n",
        (T + "test_failsafe.py", T + "test_fast_path.py", "-k", "replay or follower or ego_frames"),
    ),
    Mutant(
        "largest_clear returns the bisection's unchecked end",
        "rsca_gym/failsafe.py",
        "    return lo, c_lo",
        "    return hi, c_lo",
        (T + "test_failsafe.py",),
    ),
    Mutant(
        "the fail-safe's turning steps not checked against the lane",
        "rsca_gym/adapters/highway/following.py",
        "        band = [float(np.min(foot_lo[1:])), float(np.max(foot_hi[1:]))]",
        "        band = [float(np.min(foot_lo[1 : F + 1])), float(np.max(foot_hi[1 : F + 1]))]",
        (T + "test_following.py",),
    ),
    Mutant(
        "the agent's step and the turning checked against the road only at policy instants",
        "rsca_gym/adapters/highway/following.py",
        "        foot_lo, foot_hi = exact[:, 1] - half, exact[:, 1] + half  # frames 0..m\n",
        "        foot_lo, foot_hi = exact[:, 1] - half, exact[:, 1] + half  # frames 0..m\n"
        "        foot_lo, foot_hi = (np.concatenate([f[:1], f[F::F]]) for f in (foot_lo, foot_hi))\n",
        (T + "test_following.py",),
    ),
    Mutant(
        "a car straddling the lane's edge not a leader",
        "rsca_gym/adapters/highway/following.py",
        "(now.path_hi > y_lo) & (now.path_lo < y_hi)",
        "(now.path_lo > y_lo) & (now.path_hi < y_hi)",
        (T + "test_following.py",),
    ),
    # lane changes (issue 26)
    Mutant(
        "a car behind's duty never checked (lane changes in front of it included)",
        "rsca_gym/adapters/highway/following.py",
        "        return gap > CLEAR_MARGIN\n",
        "        return True\n",
        (T + "test_following.py", "-k", "could_not_stop"),
    ),
    Mutant(
        "the followers taken from the lanes the ego is in, not those it enters",
        "rsca_gym/adapters/highway/following.py",
        "        entered = np.array([not strip[0] <= j <= strip[1] for j in range(lanes[0], lanes[1] + 1)])",
        "        entered = np.array([strip[0] <= j <= strip[1] for j in range(lanes[0], lanes[1] + 1)])",
        (T + "test_following.py", "-k", "could_not_stop"),
    ),
    Mutant(
        "a lane change cleared of the leaders in the lanes it leaves, not those it enters",
        "rsca_gym/adapters/highway/following.py",
        "leaders = self._in_strip(now, lanes, ahead=True) if cars is None else list(cars)",
        "leaders = self._in_strip(now, strip, ahead=True) if cars is None else list(cars)",
        (T + "test_following.py", "-k", "slower_car"),
    ),
    Mutant(
        "the ego may slow down along the road faster than its last plan with a car close behind",
        "rsca_gym/adapters/highway/following.py",
        "        return not bool(np.any(new & ~(old & ahead)))",
        "        return not bool(np.any(new & ~old))",
        (T + "test_following.py", "-k", "slowing_down or close_behind"),
    ),
    Mutant(
        "the ego may move sideways into the path of a car close behind",
        "rsca_gym/adapters/highway/following.py",
        "        return not bool(np.any(new & ~(old & ahead)))",
        "        return not bool(np.any(new & ~ahead))",
        (T + "test_following.py", "-k", "sideways"),
    ),
    Mutant(
        "a car's committed lane change ignored: not a leader until its footprint enters",
        "rsca_gym/adapters/highway/following.py",
        "            np.minimum(y_lo, y_lo + shift),\n            np.maximum(y_hi, y_hi + shift),\n",
        "            y_lo,\n            y_hi,\n",
        (T + "test_following.py", "-k", "committed"),
    ),
    Mutant(
        "the duty check's shortcut reaches too short (the follower's braking distance dropped)",
        "rsca_gym/adapters/highway/following.py",
        "        reach = clearance + v_up * (self._reaction + 1) * dt + v_up**2 / (2 * self.follower_brake)\n",
        "        reach = clearance + v_up * (self._reaction + 1) * dt\n",
        (T + "test_following.py", "-k", "early_exit"),
    ),
    Mutant(
        "the plan's lower bound on x without its 1e-9 m for the sums' rounding",
        "rsca_gym/adapters/highway/following.py",
        "x_exact[m] + np.cumsum(inc) - 1e-9]",
        "x_exact[m] + np.cumsum(inc)]",
        (T + "test_following.py", "-k", "lower_bound_on_x"),
    ),
    Mutant(
        "the strip at reset the lane of the ego's centre, though its footprint straddles two",
        "rsca_gym/adapters/highway/following.py",
        "        return (int(touched[0]), int(touched[-1])) if touched.size else (first, first)",
        "        return (first, first)",
        (T + "test_following.py", "-k", "sideways"),
    ),
    # the RSCA with its guard in highway-v0's traffic (issue 26)
    Mutant(
        "the guard's smaller acceleration keeps the RSCA's certificate without the band check",
        "rsca_gym/adapters/highway/highway_v0_traffic.py",
        "(r.action[1] == float(a[1]) and self.adapter.keeps_band(env, r.action[0]))",
        "(r.action[1] == float(a[1]))",
        (T + "test_highway_v0_traffic.py",),
    ),
    Mutant(
        "the guard keeps the RSCA's certificate whatever it sends",
        "rsca_gym/adapters/highway/highway_v0_traffic.py",
        "        keeps = certified and (same or",
        "        keeps = certified or (same or",
        (T + "test_highway_v0_traffic.py",),
    ),
    Mutant(
        "a restarted RSCA adopts the guard's action in a band that holds the speed now, not on every frame",
        "rsca_gym/adapters/highway/highway_v0.py",
        "if self._holds(env, a0, c - band, c + band)]",
        "if self._holds(env, None, c - band, c + band)]",
        (T + "test_highway_v0_traffic.py",),
    ),
    Mutant(
        "the RSCA adopts the guard's action though its Supervisor certified another input",
        "rsca_gym/guarding.py",
        "        if found is None or found[1].clipped or not np.array_equal(found[1].u_applied, u):",
        "        if found is None:",
        (T + "test_highway_v0_traffic.py",),
    ),
    Mutant(
        "the wrapper sends the RSCA's action though its guard lowered the acceleration",
        "rsca_gym/wrappers.py",
        "            applied = np.array(g.action, dtype=np.float64)",
        "            applied = np.array(applied, dtype=np.float64)",
        (T + "test_highway_v0_traffic.py",),
    ),
    Mutant(
        "while the RSCA is suspended the agent's action is sent unguarded",
        "rsca_gym/guarding.py",
        "        sent = np.array(g.action, dtype=np.float64)",
        "        sent = np.array(a if dec is None else g.action, dtype=np.float64)",
        (T + "test_highway_v0_traffic.py",),
    ),
)


def _run(m: Mutant, timeout: int) -> tuple[str, float]:
    path = ROOT / m.path
    text = path.read_text()
    if text.count(m.old) != 1:
        return "does not apply", 0.0
    t0 = time.perf_counter()
    try:
        path.write_text(text.replace(m.old, m.new))
        env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
        cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *m.tests]
        try:
            res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=env)
            verdict = "survived" if res.returncode == 0 else "killed"
        except subprocess.TimeoutExpired:
            verdict = "killed (time-out)"
    finally:
        path.write_text(text)
    return verdict, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", type=int, nargs="*", help="mutant numbers to run (default: all)")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--timeout", type=int, default=900, help="seconds per mutant (default 900)")
    args = ap.parse_args(argv)
    if args.list:
        for i, m in enumerate(MUTANTS, 1):
            print(f"{i:2d}  {m.path}: {m.name}")
        return 0
    chosen = args.only or list(range(1, len(MUTANTS) + 1))
    bad = [i for i in chosen if not 1 <= i <= len(MUTANTS)]
    if bad:
        ap.error(f"--only: no mutant {bad[0]} (1..{len(MUTANTS)})")
    rows = []
    for n, i in enumerate(chosen, 1):
        m = MUTANTS[i - 1]
        print(f"[{n}/{len(chosen)}] {m.name} ...", end=" ", flush=True)
        verdict, dt = _run(m, args.timeout)
        print(f"{verdict} ({dt:.0f} s)", flush=True)
        rows.append((i, m, verdict, dt))
    print("\n| # | mutant | file | verdict | s |\n|---|---|---|---|---|")
    for i, m, verdict, dt in rows:
        print(f"| {i} | {m.name} | {m.path} | {verdict} | {dt:.0f} |")
    applied = [r for r in rows if r[2] != "does not apply"]
    survived = [r for r in applied if r[2] == "survived"]
    stale = len(rows) - len(applied)
    print(f"\n{len(applied) - len(survived)} killed, {len(survived)} survived of {len(applied)} mutants", end="")
    print(
        f" (survival rate {100 * len(survived) / max(len(applied), 1):.0f} %)"
        + (f"; {stale} do not apply" if stale else "")
    )
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
