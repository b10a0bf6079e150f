"""A gymnasium gridworld whose cells show MNIST digits (the paper's Figure 2a domain)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from ddt_lightning.checks import require, require_int_at_least

# Action -> (row step, column step): up, right, down, left.
MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))
ACTION_NAMES = ("up", "right", "down", "left")
_CELL = 28
_FRAME = 2  # pixels of frame around every cell in render()
_TERMINAL_COLOUR = (0, 200, 0)
_GRID_COLOUR = (60, 60, 60)
_AGENT_COLOUR = (255, 40, 40)


def check_digits(digits: Sequence[int]) -> tuple[int, ...]:
    """Validate a digit set: non-empty, distinct, every digit in 0-9; returns it sorted."""
    digits = list(digits)
    require(len(digits) >= 1, "digits", "a non-empty list of digits in 0-9", digits)
    require(all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d <= 9 for d in digits), "digits",
            "a list of digits in 0-9", digits)
    require(len(set(digits)) == len(digits), "digits", "a list of distinct digits", digits)
    return tuple(sorted(digits))


def digit_reward_table(digits: Sequence[int], digit_rewards: Mapping[int, float] | None = None) -> torch.Tensor:
    """Reward of each digit 0-9 as ``[10]`` float (the identity when ``digit_rewards`` is None; NaN off the set)."""
    table = torch.full((10,), float("nan"))
    for digit in digits:
        if digit_rewards is None:
            table[digit] = float(digit)
        else:
            require(digit in digit_rewards, "digit_rewards", f"a reward for each digit in {list(digits)}",
                    dict(digit_rewards))
            table[digit] = float(digit_rewards[digit])
    require(bool(torch.isfinite(table[list(digits)]).all()), "digit_rewards", "finite numbers",
            dict(digit_rewards or {}))
    return table


class MNISTGridworldEnv(gym.Env):
    """An ``N x N`` grid of MNIST images; the agent starts top-left and the episode ends at the bottom-right cell.

    The observation is the image of the agent's cell, uint8 ``(1, 28, 28)``.  Actions 0-3 move up,
    right, down, left; a move into the wall stays put.  The reward of a step is the digit reward of
    the cell the agent acted in (``r(s, a)``), so an episode's return is the sum of the digit rewards of
    every observation it acted on.  ``reset`` fills every cell with an image drawn uniformly from the
    images of the digit set; the same seed gives the same grid.  ``info`` carries ``image_id`` (index
    into the image pool), ``digit`` and ``position`` of the current cell.

    Args:
        grid_size: cells per side, at least 2.
        digits: the digit set the cells are drawn from.
        digit_rewards: reward of each digit (the identity when None).
        max_steps: steps before the episode is truncated.
        images: an image pool ``[S, 28, 28]`` uint8 to draw from; read from MNIST under ``root`` when None.
        labels: the pool's digit labels ``[S]`` (required with ``images``).
        root: MNIST folder (holds ``MNIST/raw``), used when ``images`` is None.
        train: use MNIST's train split (else its test split).
        download: download MNIST into ``root`` when missing.
        render_mode: None or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        grid_size: int = 5,
        digits: Sequence[int] = (0, 1),
        digit_rewards: Mapping[int, float] | None = None,
        max_steps: int = 100,
        images: np.ndarray | torch.Tensor | None = None,
        labels: np.ndarray | torch.Tensor | None = None,
        root: str | Path = "data",
        train: bool = True,
        download: bool = True,
        render_mode: str | None = None,
    ) -> None:
        require_int_at_least(grid_size, "grid_size", 2)
        require_int_at_least(max_steps, "max_steps", 1)
        require(render_mode is None or render_mode in self.metadata["render_modes"], "render_mode",
                "None or 'rgb_array'", render_mode)
        self.digits = check_digits(digits)
        self.reward_table = digit_reward_table(self.digits, digit_rewards).numpy()
        if images is None:
            from ddt_lightning.envs.mnist_images import load_mnist  # imports torchvision: only when reading files

            images, labels = load_mnist(root, train=train, download=download)
        require(labels is not None, "labels", "given with images", None)
        images, labels = np.asarray(images, dtype=np.uint8), np.asarray(labels, dtype=np.int64)
        require(images.ndim == 3 and images.shape[1:] == (_CELL, _CELL), "images", "an array [S, 28, 28]",
                images.shape)
        require(labels.shape == images.shape[:1], "labels", f"of shape ({images.shape[0]},)", labels.shape)
        self.images, self.labels = images, labels
        self.pool = np.flatnonzero(np.isin(labels, self.digits))  # image ids the grid draws from
        require(self.pool.size >= 1, "images", f"at least one image of the digits {list(self.digits)}",
                "none")
        self.grid_size, self.max_steps, self.render_mode = grid_size, max_steps, render_mode
        self.observation_space = gym.spaces.Box(0, 255, (1, _CELL, _CELL), dtype=np.uint8)
        self.action_space = gym.spaces.Discrete(len(MOVES))
        self.terminal = (grid_size - 1, grid_size - 1)
        self.grid_image_ids = np.zeros((grid_size, grid_size), dtype=np.int64)
        self.agent = (0, 0)
        self.steps = 0

    @property
    def grid_labels(self) -> np.ndarray:
        """Digit label of every cell ``[N, N]``."""
        return self.labels[self.grid_image_ids]

    def _observation(self) -> np.ndarray:
        return self.images[self.grid_image_ids[self.agent]][None].copy()

    def _info(self) -> dict[str, Any]:
        image_id = int(self.grid_image_ids[self.agent])
        return {"image_id": image_id, "digit": int(self.labels[image_id]), "position": self.agent}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Draw a fresh grid (from ``seed`` when given) and put the agent in the top-left cell."""
        super().reset(seed=seed)
        cells = self.grid_size * self.grid_size
        self.grid_image_ids = self.np_random.choice(self.pool, size=cells).reshape(self.grid_size, self.grid_size)
        self.agent, self.steps = (0, 0), 0
        return self._observation(), self._info()

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Move; the reward is the digit reward of the cell acted in."""
        require(self.action_space.contains(action), "action", "one of 0, 1, 2, 3", action)
        reward = float(self.reward_table[self.labels[self.grid_image_ids[self.agent]]])
        row_step, column_step = MOVES[int(action)]
        last = self.grid_size - 1
        self.agent = (min(max(self.agent[0] + row_step, 0), last), min(max(self.agent[1] + column_step, 0), last))
        self.steps += 1
        terminated = self.agent == self.terminal
        truncated = not terminated and self.steps >= self.max_steps
        return self._observation(), reward, terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        """RGB array ``[H, W, 3]``: the digits in white, the agent's digit in red, the terminal cell framed green."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; make the env with render_mode='rgb_array'.")
            return None
        pitch = _CELL + 2 * _FRAME
        canvas = np.zeros((self.grid_size * pitch, self.grid_size * pitch, 3), dtype=np.uint8)
        for row in range(self.grid_size):
            for column in range(self.grid_size):
                top, left = row * pitch, column * pitch
                frame = _TERMINAL_COLOUR if (row, column) == self.terminal else _GRID_COLOUR
                canvas[top:top + pitch, left:left + pitch] = frame
                image = self.images[self.grid_image_ids[row, column]].astype(np.float32) / 255.0
                colour = _AGENT_COLOUR if (row, column) == self.agent else (255, 255, 255)
                cell = (image[..., None] * np.asarray(colour, dtype=np.float32)).astype(np.uint8)
                canvas[top + _FRAME:top + _FRAME + _CELL, left + _FRAME:left + _FRAME + _CELL] = cell
        return canvas

