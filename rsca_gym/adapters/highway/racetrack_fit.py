"""The racetrack's model fits: an exploration driver, a minimax fit with D from held-out data, and
the fits shipped for racetrack-v0's configurations.

The linearised Euler model of ``racetrack.py`` is exact at the centre line and zero slip only; at
racetrack-v0's default 5 Hz policy (three simulation frames per action) its worst residual,
±[0.055 m, 0.012 rad] over the shield's X x U, leaves no tube design. The same linear structure
fitted to exploration data so that its *worst* residual is smallest (``model_fit.minimax_rows``)
does better, and D is then measured on episodes the fit did not see, times a stated margin:

    fit = fit_racetrack_model(gym.make("racetrack-v0", config={"other_vehicles": 0}), HighwayRacetrackAdapter())

``SHIPPED`` holds the fits made this way (``scripts/fit_racetrack_model.py`` reproduces them);
``HighwayRacetrackAdapter`` uses the one made for the env's configuration by default and refuses
a configuration none was made for. D is measured, not proven: the monitor checks every residual
at run time and reports a breach.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from ...model import LinearModel
from ...model_fit import minimax_rows
from .common import collect_transitions

__all__ = ["SHIPPED", "RacetrackExploration", "RacetrackFit", "fit_key", "fit_racetrack_model", "shipped_fit"]

FIT_MARGIN = 1.2  # D = this x the largest held-out residual


def fit_key(env: gym.Env, adapter) -> dict:
    """What a fit depends on: the track (a digest of its lanes, ``adapter.track_digest``; the
    adapter must be bound), the env's policy and simulation frequencies and the car's speed, and
    the adapter's caps (which set the shield's X x U the data is taken in)."""
    cfg = env.unwrapped.config
    return {
        "track": adapter.track_digest,
        "policy_frequency": int(cfg["policy_frequency"]),
        "simulation_frequency": int(cfg["simulation_frequency"]),
        "speed": round(float(env.unwrapped.vehicle.speed), 6),
        "max_heading_error": round(float(adapter.max_heading_error), 6),
        "max_slip": round(float(adapter.max_slip), 6),
    }


@dataclass(frozen=True)
class RacetrackFit:
    """A model ``x~+ = A x~ + B u~ + E w + d`` (steady-cornering coordinates, see ``racetrack.py``)
    with D = ``margin`` x the largest residual on held-out episodes (``held_out_max``, m and rad).

    ``key``: the configuration it was made for (``fit_key``); ``samples``: (fit, held-out) rows."""

    key: tuple[tuple[str, float], ...]
    A: tuple[tuple[float, ...], ...]
    B: tuple[tuple[float, ...], ...]
    E: tuple[tuple[float, ...], ...]
    held_out_max: tuple[float, ...]
    margin: float
    samples: tuple[int, int]

    @property
    def D(self) -> tuple[float, ...]:
        """The disturbance box's half-widths (m, rad): ``margin * held_out_max``, rounded up to 1e-4."""
        return tuple(float(np.ceil(self.margin * h * 1e4) / 1e4) for h in self.held_out_max)

    def model(self, ts: float, vx: float) -> LinearModel:
        return LinearModel(np.array(self.A), np.array(self.B), np.array(self.E), ts=ts, vx=vx)

    def matches(self, key: dict) -> bool:
        return dict(self.key) == key


def fit_racetrack_model(
    env: gym.Env,
    adapter,
    episodes: int = 10,
    held_out: int = 10,
    seed: int = 0,
    max_steps: int = 300,
    margin: float = FIT_MARGIN,
) -> RacetrackFit:
    """Fit [A B E] by minimax on ``episodes`` exploration episodes (seeds ``seed, ...``) and measure
    D on ``held_out`` others (seeds ``seed + 1000, ...``), at most ``max_steps`` steps each, both
    against the preview anchored at the step and a step earlier (``residual_previews``). Run it
    without traffic: the other cars do not move the ego. A few minutes at 5 Hz on 2 cores."""
    if not margin >= 1.0:
        raise ValueError(f"margin must be >= 1 (a safety factor on the held-out residuals), got {margin!r}")
    fit = collect_transitions(env, adapter, None, episodes, seed, max_steps)
    rows, _ = minimax_rows(np.c_[fit.x, fit.u, fit.psi], fit.x_next)
    n, m = fit.x.shape[1], fit.u.shape[1]
    lin = adapter.road_model(env)
    model = LinearModel(rows[:, :n], rows[:, n : n + m], rows[:, n + m :], ts=lin.ts, vx=lin.vx)
    test = collect_transitions(env, adapter, None, held_out, seed + 1000, max_steps)
    worst = np.max(np.abs(test.residuals(model)), axis=0)
    key = tuple(sorted(fit_key(env, adapter).items()))

    def rows_of(M: np.ndarray) -> tuple[tuple[float, ...], ...]:
        return tuple(tuple(float(v) for v in r) for r in M)

    return RacetrackFit(
        key,
        rows_of(model.A),
        rows_of(model.B),
        rows_of(model.E),
        tuple(float(v) for v in worst),
        float(margin),
        (len(fit.x), len(test.x)),
    )


# made by ``python scripts/fit_racetrack_model.py`` (this machine, highway-env 1.10), the adapter's
# default caps: at 5 Hz held-out max |d| ±[0.0216 m, 0.0134 rad] (the linearised model's ±[0.0558,
# 0.0134]), at 15 Hz ±[0.0029, 0.0038] (±[0.0101, 0.0037]); D = 1.2 x those, rounded up
RACETRACK_V0 = "5c50a45d7cf1878d"  # racetrack-v0's (and racetrack-v1's: the same lanes) track digest
SHIPPED: tuple[RacetrackFit, ...] = (
    RacetrackFit(
        key=(
            ("max_heading_error", 0.25),
            ("max_slip", 0.25),
            ("policy_frequency", 5),
            ("simulation_frequency", 15),
            ("speed", 10.0),
            ("track", RACETRACK_V0),
        ),
        A=((0.9995335171402996, 1.9179530592151093), (0.00024651656768435884, 1.0106643500946006)),
        B=((2.4344145030494433,), (0.7954017018267615,)),
        E=((-0.034419073853800296,), (-0.1860438904284292,)),
        held_out_max=(0.021639153723560733, 0.013437435706763534),
        margin=1.2,
        samples=(4286, 4950),
    ),
    RacetrackFit(
        key=(
            ("max_heading_error", 0.25),
            ("max_slip", 0.25),
            ("policy_frequency", 15),
            ("simulation_frequency", 15),
            ("speed", 10.0),
            ("track", RACETRACK_V0),
        ),
        A=((0.9999395430605729, 0.6506347212270315), (0.0003853434243176031, 1.0029027322184358)),
        B=((0.6500987979759213,), (0.26335908271500663,)),
        E=((-0.0017108360656930802,), (-0.20803753988454965,)),
        held_out_max=(0.002895826354162856, 0.0037558230398652137),
        margin=1.2,
        samples=(5594, 5488),
    ),
)


def shipped_fit(env: gym.Env, adapter) -> RacetrackFit | None:
    """The shipped fit made for this env's configuration and the adapter's caps, if any."""
    key = fit_key(env, adapter)
    return next((f for f in SHIPPED if f.matches(key)), None)


class RacetrackExploration:
    """A driver that excites the shield's X x U on the racetrack, for ``estimate_disturbance_box``.

    It tracks a lateral target that changes every 10-40 steps (half the time near a road edge),
    with the curvature feedforward, random slip added near the target and bang-bang slip held 2-6
    steps a third of the time; a centring law takes over near the edge of X. Reads the true state
    through the adapter; SB3 ``predict`` interface.
    """

    def __init__(self, adapter, env: gym.Env, seed: int = 0) -> None:
        self.adapter, self.env = adapter, env
        self.rng = np.random.default_rng(seed)
        self._target, self._stay, self._bang, self._u, self._hold = 0.0, 0, False, 0.0, 0

    def predict(self, obs, deterministic: bool = True):
        ad, rng, env = self.adapter, self.rng, self.env
        x = ad.state(env)
        X, U = ad.shield_boxes(env)
        um, e = float(U.ub[0]), float(X.ub[0])
        if self._stay <= 0:
            side = float(rng.choice([-1.0, 1.0]))
            self._target = side * (0.9 * e if rng.random() < 0.5 else float(rng.uniform(0.0, 0.9 * e)))
            self._stay, self._bang = int(rng.integers(10, 41)), bool(rng.random() < 0.33)
        self._stay -= 1
        if self._hold <= 0:
            self._u = float(rng.choice([-um, um]) if self._bang else rng.uniform(-um, um))
            self._hold = int(rng.integers(2, 7))
        self._hold -= 1
        track = -0.08 * (x[0] - self._target) - 0.6 * x[1]  # u~ = 0 is steady cornering
        centre = -0.08 * x[0] - 0.6 * x[1]
        near_edge = float(np.clip(5.0 * (max(abs(x[0]) / e, abs(x[1]) / float(X.ub[1])) - 0.75), 0.0, 1.0))
        u = self._u if self._bang else 0.5 * track + 0.5 * self._u * (1.0 - min(abs(x[0] - self._target) / 1.5, 1.0))
        u = (1.0 - near_edge) * u + near_edge * centre
        return ad.to_action(np.array([float(np.clip(u, -um, um))])), None
