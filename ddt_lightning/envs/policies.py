"""Seeded rollout policies: uniform random moves in any gymnasium env, and the gridworld's walks to its terminal."""

from __future__ import annotations

import warnings

import numpy as np
import torch

from ddt_lightning.envs.gym_envs import make_env
from ddt_lightning.envs.mnist_gridworld import MNISTGridworldEnv

GRIDWORLD_POLICIES = ("random", "epsilon_greedy")


def random_rollouts(env_id: str, num_trajectories: int, horizon: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Roll out a uniformly random policy for exactly ``horizon`` steps per trajectory, ignoring the done flag.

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
            # The message starts with a colour code; only gymnasium's CartPole issues it.
            warnings.filterwarnings(
                "ignore", message=r"(\x1b\[\d+m)?WARN: You are calling 'step\(\)' even though this environment has "
                r"already returned terminated = True", category=UserWarning,
                module=r"gymnasium\.envs\.classic_control\.cartpole\Z")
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


def toward_terminal_actions(position: tuple[int, int], grid_size: int) -> list[int]:
    """The gridworld moves that bring ``position`` one step closer to the bottom-right terminal cell."""
    actions = []
    if position[0] < grid_size - 1:
        actions.append(2)
    if position[1] < grid_size - 1:
        actions.append(1)
    return actions


def gridworld_rollouts(
    env: MNISTGridworldEnv, num_trajectories: int, policy: str, epsilon: float, seed: int
) -> list[list[int]]:
    """Image ids (into ``env.images``) of the cells acted in, one list per episode.

    Episode ``n`` resets with a seed drawn from ``seed``, so the data depend on the seed alone.
    ``policy`` is one of :data:`GRIDWORLD_POLICIES`: ``random`` moves uniformly; ``epsilon_greedy``
    takes a random move with probability ``epsilon``, else a move toward the terminal.
    """
    rng = np.random.default_rng(seed)
    episodes = []
    for episode_seed in rng.integers(0, 2**31 - 1, size=num_trajectories):
        _, info = env.reset(seed=int(episode_seed))
        image_ids, done = [], False
        while not done:
            image_ids.append(info["image_id"])
            if policy == "random" or rng.random() < epsilon:
                action = int(rng.integers(4))
            else:
                action = int(rng.choice(toward_terminal_actions(info["position"], env.grid_size)))
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        episodes.append(image_ids)
    return episodes
