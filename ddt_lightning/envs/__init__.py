"""Gymnasium environments; importing this package registers them."""

import gymnasium as gym

from ddt_lightning.envs.mnist_gridworld import MNISTGridworldEnv

MNIST_GRIDWORLD_ID = "ddt_lightning/MNISTGridworld-v0"

if MNIST_GRIDWORLD_ID not in gym.registry:
    gym.register(id=MNIST_GRIDWORLD_ID, entry_point="ddt_lightning.envs.mnist_gridworld:MNISTGridworldEnv")

__all__ = ["MNIST_GRIDWORLD_ID", "MNISTGridworldEnv"]
