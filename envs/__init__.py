"""Gymnasium environment `armtraj/ArmReach-v0` and stable-baselines3 baselines.

Importing this package registers the environment; nothing else runs at import time.
"""

from __future__ import annotations

import gymnasium as gym

#: Gymnasium id of the reaching environment.
ENV_ID = "armtraj/ArmReach-v0"
#: Truncation horizon of the registration (steps of ``dt``; 2 s at the default 0.01 s).
MAX_EPISODE_STEPS = 200


def _register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="armtraj.envs.arm_reach:ArmReachEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
        )


_register()

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS"]
