"""The learned reward in place of an env's: a gymnasium ``Wrapper`` and an SB3 ``VecEnvWrapper``.

Both score step ``t`` by the learned reward of the state ``s_t`` the action was taken in, as the data's labeller
scored the states that snippets sum. The state after an episode's last step (SB3's
``infos[i]["terminal_observation"]``) is never scored; after an auto-reset the reset observation is the next
scored state. The env's own reward stays in ``info["env_reward"]``.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from ddt_lightning.checks import ConfigError, require
from ddt_lightning.reward.loading import LearnedReward, require_hard_reward


def require_env_fits(reward: LearnedReward, observation_space: gym.Space, hard: bool = False) -> None:
    """Fail in one line, naming both sizes, unless the env's observations give the reward its input features.

    Raises:
        ConfigError: for ``hard`` on a net without a hard reward, a reward whose data come from no env, an env whose
            observations differ in shape from the reward's env, or a net whose input size differs from the number
            of features its data take from an observation.
    """
    require_hard_reward(reward.net, hard)
    expected = reward.observation_shape
    if expected is None:
        reward.features(np.zeros(1))  # fails, saying that the data come from no env
    actual = getattr(observation_space, "shape", None)
    if actual is None or tuple(actual) != expected:
        where = reward.env_id or f"the env of its {reward.data_config['class_path'].rpartition('.')[2]} data"
        size = math.prod(actual) if actual is not None else None
        raise ConfigError(
            f"env's observation shape must be {expected} (size {math.prod(expected)}) as in {where}, which the reward "
            f"was fit on and whose observations give its {reward.net.input_dim} input features, but got {actual} "
            f"(size {size}).")
    features = reward.features(np.zeros((1, *expected), dtype=observation_space.dtype)).shape[-1]
    require(features == reward.net.input_dim, "the reward's input size",
            f"the {features} features its data take from an env observation", reward.net.input_dim)


class LearnedRewardWrapper(gym.Wrapper):
    """A gymnasium env whose reward of step ``t`` is the learned reward of ``s_t``, the state the action was taken in.

    Args:
        env: an env with the observations the reward was fit on.
        reward: the learned reward (:func:`~ddt_lightning.reward.load_reward`).
        hard: use the net's hard reward (a tree's most probable leaf) instead of its soft one.

    Raises:
        ConfigError: as :func:`require_env_fits`.
    """

    def __init__(self, env: gym.Env, reward: LearnedReward, hard: bool = False) -> None:
        require_env_fits(reward, env.observation_space, hard)
        super().__init__(env)
        self.reward, self.hard = reward, hard
        self._state: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """Reset the env; its first observation is the first scored state."""
        observation, info = self.env.reset(seed=seed, options=options)
        self._state = np.array(observation, copy=True)  # a wrapper above may overwrite, in place, what it is handed
        return observation, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        """Step the env; the reward scores the state the action was taken in, and ``info["env_reward"]`` the env's."""
        if self._state is None:
            raise gym.error.ResetNeeded("Cannot call step() before reset() on a LearnedRewardWrapper.")
        reward = float(self.reward(self._state[None], self.hard)[0])
        observation, env_reward, terminated, truncated, info = self.env.step(action)
        self._state = np.array(observation, copy=True)
        return observation, reward, terminated, truncated, {**info, "env_reward": env_reward}


class LearnedRewardVecEnvWrapper(VecEnvWrapper):
    """An SB3 VecEnv whose rewards are the learned reward of the states the actions were taken in, one net call a step.

    Args:
        venv: a VecEnv with the observations the reward was fit on.
        reward: the learned reward (:func:`~ddt_lightning.reward.load_reward`).
        hard: use the net's hard reward (a tree's most probable leaf) instead of its soft one.

    Raises:
        ConfigError: as :func:`require_env_fits`.
    """

    def __init__(self, venv: VecEnv, reward: LearnedReward, hard: bool = False) -> None:
        require_env_fits(reward, venv.observation_space, hard)
        super().__init__(venv)
        self.reward, self.hard = reward, hard
        self._states: np.ndarray | None = None

    def reset(self) -> VecEnvObs:
        """Reset every env; their observations are the first scored states."""
        observations = self.venv.reset()
        self._states = np.array(observations, copy=True)  # a wrapper below may hand out a buffer it overwrites
        return observations

    def step_wait(self) -> VecEnvStepReturn:
        """Step every env; ``rewards[i]`` scores the state env ``i`` acted in, ``infos[i]["env_reward"]`` its own."""
        if self._states is None:
            raise gym.error.ResetNeeded("Cannot call step() before reset() on a LearnedRewardVecEnvWrapper.")
        observations, env_rewards, dones, infos = self.venv.step_wait()
        rewards = self.reward(self._states, self.hard).numpy().astype(np.float32, copy=False)
        for info, env_reward in zip(infos, env_rewards):
            info["env_reward"] = float(env_reward)
        # After an auto-reset, observations[i] is the reset state: the next one scored (never the terminal one).
        self._states = np.array(observations, copy=True)
        return observations, rewards, dones, infos
