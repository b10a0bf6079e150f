"""Envs for training policies on a learned reward: they never terminate, so no episode end leaks the true reward.

:class:`FixedHorizonCartPole` is gymnasium's CartPole run for a fixed number of steps, scored by the paper's
labeller; :func:`policy_env` gives that for CartPole and wraps any other env so that it never terminates.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control import CartPoleEnv

from ddt_lightning.checks import require, require_choice, require_int_at_least
from ddt_lightning.envs.cartpole import upright
from ddt_lightning.envs.gym_envs import make_env

FIXED_HORIZON_CARTPOLE_ID = "ddt_lightning/FixedHorizonCartPole-v0"
STARTS = ("standard", "side")
#: The side start's range of the initial cart position x0, around the track's edge at 2.4.
SIDE_START_X = (2.35, 2.45)
#: The env ids whose policy env is :class:`FixedHorizonCartPole` (and so have a side start).
CARTPOLE_IDS = ("CartPole-v0", "CartPole-v1", FIXED_HORIZON_CARTPOLE_ID)


class FixedHorizonCartPole(CartPoleEnv):
    """Gymnasium's CartPole for exactly ``horizon`` steps: it never terminates and truncates at ``horizon``.

    The reward of step ``t`` is 1.0 when the state ``s_t`` the action was taken in is inside the limits
    (:func:`~ddt_lightning.envs.cartpole.upright`: ``|x| <= 2.4`` and ``|theta| <= 12 deg``), else 0.0, so a cart
    that leaves the limits and comes back scores again; the return is the number of in-limit steps. The physics
    keep running past the limits, so the observation space is unbounded.

    Args:
        horizon: steps per episode.
        start: ``"standard"`` (gymnasium's start: every state entry uniform in [-0.05, 0.05]) or ``"side"``
            (the same, with the cart at ``x0`` uniform in [2.35, 2.45], at the track's edge).
        render_mode: as gymnasium's CartPole.
    """

    def __init__(self, horizon: int = 200, start: str = "standard", render_mode: str | None = None) -> None:
        require_int_at_least(horizon, "horizon", 1)
        require_choice(start, "start", STARTS)
        super().__init__(render_mode=render_mode)
        self.horizon, self.start = horizon, start
        high = np.full(4, np.finfo(np.float32).max, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Gymnasium's start (the same state for the same seed), with the cart moved to the side for ``side``."""
        observation, info = super().reset(seed=seed, options=options)
        if self.start == "side":
            self.state[0] = self.np_random.uniform(*SIDE_START_X)
            observation = np.array(self.state, dtype=np.float32)
        self.steps = 0
        return observation, info

    def step(self, action: int) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict]:
        """One step of CartPole's physics; the reward scores the state the action was taken in."""
        if self.state is None:
            raise gym.error.ResetNeeded("Cannot call step() before reset() on FixedHorizonCartPole.")
        # Scored as the agent saw it (float32), as the data's labeller scores recorded observations.
        x, _, theta, _ = np.asarray(self.state, dtype=np.float32)
        reward = float(upright(x, theta))
        # CartPoleEnv counts steps past its own termination only to warn about them; this env never terminates.
        self.steps_beyond_terminated = None
        observation, _, _, _, info = super().step(action)
        self.steps += 1
        return observation, reward, False, self.steps >= self.horizon, info


class NeverTerminate(gym.Wrapper):
    """An env whose ``terminated`` is always False: it runs on until its time limit truncates it."""

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        """Step the env and drop its termination."""
        observation, reward, _terminated, truncated, info = self.env.step(action)
        return observation, reward, False, truncated, info


def has_side_start(env_id: str) -> bool:
    """Whether ``env_id``'s policy env has a side start (only CartPole's does)."""
    return env_id in CARTPOLE_IDS


def policy_env(env_id: str, horizon: int, start: str = "standard") -> gym.Env:
    """The env to train a policy in for a reward fit on ``env_id``: it never terminates and truncates at ``horizon``.

    CartPole gives :class:`FixedHorizonCartPole`; any other id the env made with its time limit at ``horizon`` and
    its termination dropped (:class:`NeverTerminate`), as the training data were rolled out.

    Raises:
        ConfigError: for an unknown ``start``, ``start="side"`` on an env other than CartPole, or an unknown id.
    """
    require_int_at_least(horizon, "horizon", 1)
    require_choice(start, "start", STARTS)
    if has_side_start(env_id):
        return gym.make(FIXED_HORIZON_CARTPOLE_ID, horizon=horizon, start=start)
    require(start == "standard", "start", f"'standard' for {env_id}, which has no side start", start)
    return NeverTerminate(make_env(env_id, horizon))
