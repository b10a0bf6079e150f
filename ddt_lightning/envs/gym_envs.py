"""Gymnasium environments by id: making one, and the names of its observation's entries."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ddt_lightning.checks import ConfigError, require

# What each entry of the flat observation is, for the environments whose layout we know.
FEATURE_NAMES: dict[str, tuple[str, ...]] = {
    "CartPole-v0": ("cart_position", "cart_velocity", "pole_angle", "pole_angular_velocity"),
    "CartPole-v1": ("cart_position", "cart_velocity", "pole_angle", "pole_angular_velocity"),
    "Pendulum-v1": ("cos_theta", "sin_theta", "angular_velocity"),
    "Acrobot-v1": ("cos_theta1", "sin_theta1", "cos_theta2", "sin_theta2", "angular_velocity_1",
                   "angular_velocity_2"),
    "MountainCar-v0": ("position", "velocity"),
    "MountainCarContinuous-v0": ("position", "velocity"),
}


def make_env(env_id: str, horizon: int) -> gym.Env:
    """Make ``env_id`` with its time limit set to ``horizon``, or fail naming the id."""
    try:
        return gym.make(env_id, max_episode_steps=horizon)
    except gym.error.Error as error:
        raise ConfigError(f"env_id must be a registered gymnasium environment id but got {env_id!r}.") from error


def observation_shape(env_id: str) -> tuple[int, ...]:
    """Shape of one observation of ``env_id``, which must have a Box observation space."""
    env = make_env(env_id, 1)
    try:
        require(isinstance(env.observation_space, gym.spaces.Box), "env_id", "an env with a Box observation space",
                env_id)
        return tuple(int(size) for size in env.observation_space.shape)
    finally:
        env.close()


def observation_size(env_id: str) -> int:
    """Number of entries in one flattened observation of ``env_id``."""
    return int(np.prod(observation_shape(env_id)))


def observation_names(env_id: str, size: int) -> tuple[str, ...]:
    """Names of the ``size`` observation entries of ``env_id``: known ones, else ``obs_<i>``."""
    known = FEATURE_NAMES.get(env_id)
    return known if known is not None and len(known) == size else tuple(f"obs_{i}" for i in range(size))
