"""Switching designs in Controller mode (rsca_gym.switching): highway-v0's speed ladders, where every
terminal set of a band lies in each neighbour's Controller domain, and polytope vertices."""

from __future__ import annotations

import itertools

import gymnasium as gym
import highway_env  # noqa: F401  (registers highway-v0)
import numpy as np
import pytest

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayEnvAdapter
from rsca_gym.schedule import ConstraintSchedule
from rsca_gym.sets import EmptySetError, HPolytope
from rsca_gym.sets._lp import UnboundedSetError
from rsca_gym.switching import domain_radii, steps_into_terminal_set, switch_failures


def test_vertices_of_a_box_a_triangle_and_refusals():
    P = HPolytope(np.vstack([np.eye(2), -np.eye(2)]), np.array([3.0, 5.0, 1.0, -2.0]))
    V = P.vertices()
    assert {tuple(v) for v in np.round(V, 12)} == {(3.0, 5.0), (3.0, 2.0), (-1.0, 5.0), (-1.0, 2.0)}
    tri = HPolytope(np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0], [2.0, 2.0]]), np.array([0.0, 0.0, 1.0, 2.0]))
    assert len(tri.vertices()) == 3  # a repeated row meets the others at the same points: merged
    with pytest.raises(ValueError, match="dimension 4"):
        HPolytope(np.vstack([np.eye(4), -np.eye(4)]), np.ones(8)).vertices()
    with pytest.raises(UnboundedSetError):
        HPolytope(np.array([[1.0, 0.0]]), np.array([1.0])).vertices()
    with pytest.raises(EmptySetError):
        HPolytope(
            np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]), np.array([-1.0, 0.0, 1.0, 1.0])
        ).vertices()


def ladder(hz: int):
    env = gym.make(
        "highway-v0", config={"action": {"type": "ContinuousAction"}, "vehicles_count": 0, "policy_frequency": hz}
    )
    ad = HighwayEnvAdapter()
    SafetyWrapper(env, adapter=ad).reset(seed=0)
    return env, ad, [(c, ad.band_design(env, j)) for j, c in ad.ladder()]


def test_the_ladder_lists_each_band_once_in_speed_order():
    env, ad, bands = ladder(5)
    centres = [c for c, _ in bands]
    assert centres == sorted(set(ad.centre(j) for j in range(-30, 31)))  # every distinct centre
    assert centres[0] - 2.0 == 20.0 and centres[-1] + 2.0 == 30.0  # the default speeds' ends
    env.close()
    env = gym.make(
        "highway-v0", config={"action": {"type": "ContinuousAction"}, "vehicles_count": 0, "policy_frequency": 5}
    )
    one = HighwayEnvAdapter(speeds=None)
    SafetyWrapper(env, adapter=one).reset(seed=0)
    assert one.ladder() == [(0, one.centre())]  # no ladder: one band
    env.close()


@pytest.mark.parametrize("hz", [1, 5, 15])
def test_every_band_of_the_default_ladder_can_switch_to_its_neighbours_from_its_terminal_sets(hz):
    env, ad, bands = ladder(hz)
    assert len(bands) >= 5  # the ladder spans 20-30 m/s
    around = 0
    for (_, a), (_, b) in itertools.pairwise(bands):
        for src, dst in ((a, b), (b, a)):
            assert switch_failures(src, dst, ad._episode_of(dst, 0).schedule) == []
            if hz == 5:  # the tube around them: 816 resets here (5,184 at 1 Hz)
                around += len(switch_failures(src, dst, ad._episode_of(dst, 0).schedule, tube=True))
    assert hz != 5 or around > 0  # not from every state in the tube around them (design note, step 5)
    env.close()


def test_a_neighbour_with_a_narrower_road_is_found_out():
    env, ad, bands = ladder(5)
    (_, a), (_, b) = bands[0], bands[1]
    n = ad.max_steps + 1
    lb, ub = b.X.lb.copy(), b.X.ub.copy()
    lb[0] += 4.0  # the lowest lane is no longer drivable for the neighbour: its terminal set is outside
    narrow = ConstraintSchedule(np.tile(lb, (n, 1)), np.tile(ub, (n, 1)), np.zeros(n), None)
    failed = {name for name, _ in switch_failures(a, b, narrow)}
    assert "lane0" in failed and "lane3" not in failed
    env.close()


def test_slower_bands_controller_domains_contain_the_faster_ones_along_rays():
    """Measured, not proven (rays sample the directions): at 5 Hz each slower band's Controller
    domain reaches at least as far as the faster neighbour's along every ray from a lane centre, so
    a switch down the ladder in Controller mode has a plan wherever the faster band's Controller had
    one (the basis of braking through the ladder, design note step 5)."""
    env, ad, bands = ladder(5)
    designs = [d for _, d in bands]
    X = designs[0].X
    theta = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    dirs = np.c_[np.cos(theta), np.sin(theta)] * (X.ub - X.lb) / 2
    origin = np.array([designs[0].safe_references["lane1"][0], 0.0])
    radii = [domain_radii(d, ad._episode_of(d, 0).schedule, origin, dirs, iters=25) for d in designs]
    step = 2.0 * 2.0**-25  # the bisection's resolution
    for slow, fast in itertools.pairwise(radii):
        assert np.all(slow >= fast - step), (slow - fast).min()
    assert all(np.all((r > 0.5) & (r < 2.0)) for r in radii)  # bounded by X, well inside it at the centre
    with pytest.raises(ValueError, match="not in the Controller domain"):
        domain_radii(designs[0], ad._episode_of(designs[0], 0).schedule, X.ub + 1.0, dirs)
    env.close()


@pytest.mark.parametrize("hz", [1, 5])
def test_the_terminal_law_brings_the_tube_into_the_terminal_set_in_the_steps_computed(hz):
    """An attacker's check of ``steps_into_terminal_set``, by simulation instead of LPs: for each
    row of the terminal set, the start among the vertices of terminal set ⊕ Z and the disturbance
    sequence at D's vertices that push that row furthest. After the computed j steps every row
    holds; after j - 1 some row fails (the count is not one too many)."""
    env, ad, bands = ladder(hz)
    d = bands[0][1]
    A_K, n = d.A_K, d.model.n
    for name, T in d.terminal_sets.items():
        j = steps_into_terminal_set(d, name)
        assert j is not None and j >= 1
        x_sr = d.safe_references[name]
        starts = (T.vertices()[:, None, :] + d.Z.vertices()[None, :, :]).reshape(-1, n) - x_sr
        worst = {}
        for steps in (j - 1, j):
            Ak = np.linalg.matrix_power(A_K, steps)
            rows = []
            for H_r, h_r in zip(T.H, T.h - T.H @ x_sr, strict=True):
                q = Ak @ starts[np.argmax(starts @ Ak.T @ H_r)]  # the start that pushes the row furthest
                for i in range(steps):  # and the disturbances at D's vertices that do
                    c = np.linalg.matrix_power(A_K, steps - 1 - i).T @ H_r
                    q = q + np.linalg.matrix_power(A_K, steps - 1 - i) @ (np.sign(c) * d.D.ub)
                rows.append(H_r @ q - h_r)
            worst[steps] = max(rows)
        assert worst[j] <= 1e-9, (name, worst)
        assert worst[j - 1] > 0.0, (name, worst)  # one step fewer is not enough
    env.close()
