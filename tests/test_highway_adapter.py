"""The highway-env adapter's state extraction and model (the shielded end-to-end run is open work)."""

import gymnasium as gym
import highway_env  # noqa: F401  (registers lane-keeping-v0)
import numpy as np
import pytest

from rsca_gym.adapters.highway import HighwayLaneKeepingAdapter, estimate_disturbance_box, highway_vehicle_params


@pytest.fixture(scope="module")
def env_ad():
    env = gym.make("lane-keeping-v0")
    return env, HighwayLaneKeepingAdapter()


class _Centre:
    """A gentle centring driver on the adapter's true state (steering within ±0.1 rad)."""

    def __init__(self, ad, env, rng=None, p=0.0, dmax=0.1):
        self.ad, self.env, self.rng, self.p, self.dmax = ad, env, rng or np.random.default_rng(0), p, dmax

    def predict(self, obs, deterministic=True):
        x = self.ad.state(self.env)
        u = -0.3 * x[0] - 1.0 * x[2] - 0.05 * x[1]
        if self.rng.random() < self.p:
            u = self.rng.choice([-self.dmax, self.dmax])
        return np.array([np.clip(u, -self.dmax, self.dmax) / (np.pi / 3)]), None


def test_vehicle_params_from_highway():
    from highway_env.vehicle.dynamics import BicycleVehicle

    p = highway_vehicle_params(BicycleVehicle)
    assert (p.C_af, p.m, p.l_f, p.w) == (15.0, 1.0, 2.5, 2.0)


def test_reset_puts_the_car_on_the_sine_lane_centre(env_ad):
    env, ad = env_ad
    obs, info = env.reset(seed=0)
    obs, info = ad.on_reset(env, obs, info)
    x = ad.state(env)
    np.testing.assert_allclose(x[:3], 0.0, atol=1e-6)
    assert type(env.unwrapped.lane).__name__ == "SineLane" and not env.unwrapped.lanes
    psi = ad.preview(env, 50)
    assert np.max(np.abs(psi)) > 0.1  # the sine lane curves (|kappa| up to ~1/50 1/m)


def test_model_predicts_the_simulator_closely(env_ad):
    """One-step residuals of the RK4-consistent error model while driving gently are small."""
    env, ad = env_ad
    D = estimate_disturbance_box(env, ad, _Centre(ad, env, p=0.5), episodes=3, margin=1.0, floor=0.0)
    assert np.all(D.ub < [0.005, 0.08, 0.005, 0.01]), D.ub  # exact expm instead of RK4: 0.05 in de_psi


def test_episode_needs_a_disturbance_bound(env_ad):
    env, ad = env_ad
    obs, info = env.reset(seed=0)
    ad.on_reset(env, obs, info)
    with pytest.raises(ValueError, match="estimate_disturbance_box"):
        ad.episode(env)


def test_design_exists_without_mismatch_and_says_why_not_with_it(env_ad):
    """With D = {0} the lane-keeping design exists for highway's vehicle and lane; with the
    measured mismatch it does not (a clear DesignEnvelopeError, not a silent wrong shield)."""
    from rsca_gym.design import DesignEnvelopeError

    env, _ = env_ad
    ad = HighwayLaneKeepingAdapter(disturbance_bound=1e-9)
    obs, info = env.reset(seed=0)
    ad.on_reset(env, obs, info)
    ep = ad.episode(env)
    assert ep.design.F is not None and set(ep.design.terminal_sets) == {"upper", "lower"}
    # explore the shield's whole input range (|delta| <= 0.3 rad), as the shield lets the agent do
    D = estimate_disturbance_box(env, ad, _Centre(ad, env, p=0.7, dmax=ad.max_steering), episodes=3)
    ad_measured = HighwayLaneKeepingAdapter(disturbance_bound=D)
    obs, info = env.reset(seed=0)
    ad_measured.on_reset(env, obs, info)
    with pytest.raises(DesignEnvelopeError, match=r"8\.3 m/s"):
        ad_measured.episode(env)
