"""Gymnasium environments; importing this package registers them."""

import gymnasium as gym

from ddt_lightning.envs.fixed_horizon import FIXED_HORIZON_CARTPOLE_ID, FixedHorizonCartPole, has_side_start, policy_env
from ddt_lightning.envs.mnist_gridworld import MNISTGridworldEnv

MNIST_GRIDWORLD_ID = "ddt_lightning/MNISTGridworld-v0"

if MNIST_GRIDWORLD_ID not in gym.registry:
    gym.register(id=MNIST_GRIDWORLD_ID, entry_point="ddt_lightning.envs.mnist_gridworld:MNISTGridworldEnv")
# No max_episode_steps: the env truncates at its own horizon, which a TimeLimit would override.
if FIXED_HORIZON_CARTPOLE_ID not in gym.registry:
    gym.register(id=FIXED_HORIZON_CARTPOLE_ID, entry_point="ddt_lightning.envs.fixed_horizon:FixedHorizonCartPole")

__all__ = ["FIXED_HORIZON_CARTPOLE_ID", "MNIST_GRIDWORLD_ID", "FixedHorizonCartPole", "MNISTGridworldEnv",
           "has_side_start", "policy_env"]
