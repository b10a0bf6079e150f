"""The policy's env: the reward's gym env, never terminating, with the true reward as its reward.

CartPole maps to the fixed-horizon CartPole, whose own reward is the paper's labeller. Any other env is wrapped
so that its reward is the labeller the reward's data were made with, applied to the state ``s_t`` the action was
taken in (the env's own reward stays in ``info["env_reward"]``). Training and evaluation build their envs here,
so both score the same true reward.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from ddt_lightning.data.rewards import CartPoleUprightReward, TrueReward
from ddt_lightning.envs.fixed_horizon import CARTPOLE_IDS, policy_env


class TrueRewardWrapper(gym.Wrapper):
    """Pay ``true_reward`` of the state acted in (``s_t``) instead of the env's reward (kept in
    ``info["env_reward"]``)."""

    def __init__(self, env: gym.Env, true_reward: TrueReward) -> None:
        super().__init__(env)
        self.true_reward = true_reward
        self._state: np.ndarray | None = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        """Reset, and remember the first state to be scored."""
        observation, info = self.env.reset(**kwargs)
        self._state = np.asarray(observation, dtype=np.float32)
        return observation, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Step; the reward is the true reward of the state the action was taken in."""
        observation, env_reward, terminated, truncated, info = self.env.step(action)
        state = torch.from_numpy(self._state.reshape(1, 1, -1))
        reward = float(self.true_reward(state, torch.tensor([[float(env_reward)]]))[0, 0])
        self._state = np.asarray(observation, dtype=np.float32)
        return observation, reward, terminated, truncated, {**info, "env_reward": env_reward}


def env_pays_true_reward(env_id: str, true_reward: TrueReward) -> bool:
    """Whether the policy env of ``env_id`` already pays ``true_reward`` (the fixed-horizon CartPole and the
    default labeller), so no wrapper (and no per-step cost) is needed."""
    # CARTPOLE_IDS: the ids whose policy env is the fixed-horizon CartPole, which pays the default labeller. The
    # class itself, not its name: a subclass (or a user's class of that name) may score states another way.
    return (env_id in CARTPOLE_IDS and type(true_reward) is CartPoleUprightReward
            and true_reward.class_config() == CartPoleUprightReward().class_config())


def make_true_env(env_id: str, horizon: int, start: str, true_reward: TrueReward | None) -> gym.Env:
    """The policy env of ``env_id`` (``horizon`` steps, never terminating) paying ``true_reward`` (``None``: the
    env's own reward)."""
    env = policy_env(env_id, horizon, start)
    if true_reward is None or env_pays_true_reward(env_id, true_reward):
        return env
    return TrueRewardWrapper(env, true_reward)


def true_env_factory(env_id: str, horizon: int, start: str, true_reward: TrueReward | None) -> Callable[[], gym.Env]:
    """A picklable maker of :func:`make_true_env` (DummyVecEnv takes makers)."""
    return partial(make_true_env, env_id, horizon, start, true_reward)
