import numpy as np
import pytest

from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import choose_side, ey_bounds, lane_schedule
from rsca_gym.obstacles import Obstacle, collides

C = LaneConstraints()


def test_centre_obstacle_bounds_match_paper():
    # paper Sec. VI: obstacle of width W at the centre -> W/2 + w/2 <= e_y <= R/2 - w/2
    o = Obstacle.centered(50.0, 5.0, 2.0)
    lb, ub = ey_bounds([o], 0.0, 10.0, 0.1, 100, C, "upper", car_length=0.0)
    on = (np.arange(100) * 1.0 > 50.0) & (np.arange(100) * 1.0 < 55.0)
    np.testing.assert_allclose(lb[on], 1.0 + 0.9)
    np.testing.assert_allclose(lb[~on], -7.1)
    np.testing.assert_allclose(ub, 7.1)
    lb, ub = ey_bounds([o], 0.0, 10.0, 0.1, 100, C, "lower", car_length=0.0)
    np.testing.assert_allclose(ub[on], -1.9)


def test_car_length_extends_the_interval_and_catches_short_obstacles():
    o = Obstacle.centered(50.0, 1.0, 1.0)
    # 20 m/s, 2 m per step: with a point car an obstacle between samples could be missed
    lb, _ = ey_bounds([o], 0.0, 20.0, 0.1, 60, C, "upper", car_length=0.0)
    assert np.all(lb == -7.1)
    lb, _ = ey_bounds([o], 0.0, 20.0, 0.1, 60, C, "upper", car_length=4.5)
    assert np.sum(lb > 0) >= 2


def test_side_choice():
    assert choose_side([Obstacle(40, 5, -3.0, 1.0)], C) == "upper"
    assert choose_side([Obstacle(40, 5, -1.0, 3.0)], C) == "lower"
    assert choose_side([], C) == "upper"


def test_collision_entry_exit_both_sides():
    o = Obstacle(50.0, 4.0, -1.0, 1.0)
    L = 4.5
    assert collides(0.0, 50.0, [o], 1.8, L)
    assert not collides(0.0, 50.0 - L / 2 - 1e-6, [o], 1.8, L)  # before entry
    assert collides(0.0, 50.0 - L / 2 + 1e-6, [o], 1.8, L)  # at entry
    assert collides(0.0, 54.0 + L / 2 - 1e-6, [o], 1.8, L)  # at exit
    assert not collides(0.0, 54.0 + L / 2 + 1e-6, [o], 1.8, L)  # after exit
    assert not collides(1.9 + 1e-6, 52.0, [o], 1.8, L)  # passing above
    assert collides(1.9 - 1e-6, 52.0, [o], 1.8, L)
    assert not collides(-1.9 - 1e-6, 52.0, [o], 1.8, L)  # passing below
    assert collides(-1.9 + 1e-6, 52.0, [o], 1.8, L)


def test_bad_obstacles():
    with pytest.raises(ValueError, match="length"):
        Obstacle(1.0, 0.0, 0, 1)
    with pytest.raises(ValueError, match="y_min"):
        Obstacle(1.0, 1.0, 1, 0)
    with pytest.raises(ValueError, match="finite"):
        Obstacle(float("nan"), 1.0, 0, 1)


def test_lane_schedule_shapes():
    sch = lane_schedule(C, 0.1, 12.0, 80, [Obstacle.centered(40, 3, 1)])
    assert sch.lb.shape == (80, 4) and sch.psi.shape == (80, 1) and sch.terminal == "upper"
    assert sch.padded(5).T == 85
