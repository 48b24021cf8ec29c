"""A stable-baselines3 callback that logs what the shield did during training."""

from __future__ import annotations

import numpy as np

from ..extras import require

require("stable_baselines3", "the shield's training callback")

from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

__all__ = ["ShieldStatsCallback"]


class ShieldStatsCallback(BaseCallback):
    """Per rollout: intervention rate (share of steps not in "operating" mode), detections per
    episode, constraint violations (the true state outside X_k; 0 expected under RSCA), mean
    episode return and the median certify solve time; logged under ``shield/`` and kept in
    ``self.history`` (one dict per rollout) for plots. Works with and without a shield (then the
    intervention numbers are 0). ``violations_total`` counts every violation since the start.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.history: list[dict] = []
        self.violations_total = 0
        self._reset_rollout()

    def _reset_rollout(self) -> None:
        self._steps = self._intervened = self._detections = self._violations = 0
        self._episodes = 0
        self._returns: list[float] = []
        self._solve_times: list[float] = []

    def _on_rollout_start(self) -> None:
        self._reset_rollout()

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            self._steps += 1
            sh = info.get("shield")
            if sh is not None:
                self._intervened += bool(sh["intervened"])
                self._detections += bool(sh["detection"])
                if sh["solve_time_s"]:
                    self._solve_times.append(sh["solve_time_s"])
            if info.get("constraint_violation", False):
                self._violations += 1
            ep = info.get("episode")  # from the Monitor wrapper
            if ep is not None:
                self._episodes += 1
                self._returns.append(float(ep["r"]))
        return True

    def _on_rollout_end(self) -> None:
        self.violations_total += self._violations
        row = {
            "timesteps": int(self.num_timesteps),
            "intervention_rate": self._intervened / max(self._steps, 1),
            "detections_per_episode": self._detections / max(self._episodes, 1),
            "violations": self._violations,
            "violations_total": self.violations_total,
            "episodes": self._episodes,
            "episode_return": float(np.mean(self._returns)) if self._returns else float("nan"),
            "solve_time_median_us": 1e6 * float(np.median(self._solve_times)) if self._solve_times else 0.0,
        }
        self.history.append(row)
        for k, v in row.items():
            if k != "timesteps":
                self.logger.record(f"shield/{k}", v)
