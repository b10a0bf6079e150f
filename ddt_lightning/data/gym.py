"""Seeded rollouts of a gymnasium environment that ignore the done flag."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import torch

import ddt_lightning.envs  # noqa: F401  (registers the package's environments, so make_env finds them by id)
from ddt_lightning.checks import ConfigError, require


def make_env(env_id: str, horizon: int) -> gym.Env:
    """Make ``env_id`` with its time limit set to ``horizon``, or fail naming the id."""
    try:
        return gym.make(env_id, max_episode_steps=horizon)
    except gym.error.Error as error:
        raise ConfigError(f"env_id must be a registered gymnasium environment id but got {env_id!r}.") from error


def observation_size(env_id: str) -> int:
    """Number of entries in one flattened observation of ``env_id``."""
    env = make_env(env_id, 1)
    try:
        require(isinstance(env.observation_space, gym.spaces.Box), "env_id", "an env with a Box observation space",
                env_id)
        return int(np.prod(env.observation_space.shape))
    finally:
        env.close()


def random_rollouts(env_id: str, num_trajectories: int, horizon: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll out a uniformly random policy for exactly ``horizon`` steps per trajectory.

    Returns raw observations ``[N, T, F_raw]`` (the state each action was taken in)
    and the env's rewards ``[N, T]``.  Trajectory ``n`` resets with seed ``seed + n``
    so the data depend on the seed alone.
    """
    env = make_env(env_id, horizon)
    obs_size = int(np.prod(env.observation_space.shape))
    observations = np.empty((num_trajectories, horizon, obs_size), dtype=np.float32)
    rewards = np.empty((num_trajectories, horizon), dtype=np.float32)
    try:
        with warnings.catch_warnings():
            # The paper keeps stepping after the pole falls so that the episode end
            # leaks no reward information; gymnasium warns on every such step, and
            # that is exactly the behaviour we want here.
            warnings.filterwarnings("ignore", message=r".*already returned terminated = True.*")
            warnings.filterwarnings("ignore", message=r".*step\(\)` even though this environment.*")
            for n in range(num_trajectories):
                obs, _ = env.reset(seed=seed + n)
                env.action_space.seed(seed + n)
                for t in range(horizon):
                    observations[n, t] = np.asarray(obs, dtype=np.float32).reshape(-1)
                    obs, reward, _terminated, _truncated, _ = env.step(env.action_space.sample())
                    rewards[n, t] = reward
    finally:
        env.close()
    return torch.from_numpy(observations), torch.from_numpy(rewards)
