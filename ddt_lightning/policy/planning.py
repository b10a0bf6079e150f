"""Exact planning in the MNIST gridworld: finite-horizon value iteration on a per-cell reward, vectorised over grids.

The dynamics are :class:`~ddt_lightning.envs.mnist_gridworld.MNISTGridworldEnv`'s: a move (``MOVES``) into the
wall stays put, reaching the env's terminal cell ends the episode, and the episode is truncated after
``max_steps`` steps. The reward of a step is the reward of the cell acted in, so the terminal cell's reward is
never collected. Time index ``t`` counts the steps already taken (``0 <= t < H``); a policy is time-indexed,
``[G, H, N, N]`` actions, because with a step limit the best move depends on the steps left.

Values are ``V_t(s)``, the expected sum of the rewards of steps ``t .. H-1`` from cell ``s``; ``V_H = 0`` and
the terminal cell's value is 0 at every ``t``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import ArrayLike

from ddt_lightning.checks import require, require_int_at_least
from ddt_lightning.envs.mnist_gridworld import MOVES, MNISTGridworldEnv

#: A reward on raw observations: uint8 images ``[B, 1, 28, 28]`` -> rewards ``[B]``.
ImageReward = Callable[[torch.Tensor], torch.Tensor]
#: The settings of :func:`plan_on_learned_reward` that an MNIST gridworld data module's ``init_args`` also hold
#: (same names and meaning), so that a reward is planned on in the env it was fit in.
ENV_SETTINGS = ("grid_size", "digits", "digit_rewards", "max_steps", "root", "download")


@dataclass(frozen=True)
class GridDynamics:
    """The gridworld's deterministic dynamics on an ``N x N`` grid, for ``horizon`` steps.

    Attributes:
        grid_size: cells per side ``N``.
        horizon: steps ``H`` before truncation (the env's ``max_steps``).
        terminal: the ``(row, column)`` cell whose arrival ends the episode.
    """

    grid_size: int
    horizon: int
    terminal: tuple[int, int]

    @classmethod
    def of(cls, env: MNISTGridworldEnv) -> GridDynamics:
        """The dynamics of ``env``: its grid size, step limit and terminal cell."""
        return cls(env.grid_size, env.max_steps, tuple(env.terminal))

    @property
    def num_cells(self) -> int:
        """``N * N``; cell ``(row, column)`` is index ``row * N + column``."""
        return self.grid_size * self.grid_size

    @property
    def terminal_index(self) -> int:
        """Flat index of the terminal cell."""
        return self.terminal[0] * self.grid_size + self.terminal[1]

    def next_cells(self) -> np.ndarray:
        """Flat index of the cell each action leads to from each cell ``[N * N, A]`` (walls keep the agent in place)."""
        rows, columns = np.divmod(np.arange(self.num_cells), self.grid_size)
        last = self.grid_size - 1
        steps = np.asarray(MOVES)
        next_rows = np.clip(rows[:, None] + steps[None, :, 0], 0, last)
        next_columns = np.clip(columns[:, None] + steps[None, :, 1], 0, last)
        return next_rows * self.grid_size + next_columns


@dataclass(frozen=True)
class Plan:
    """A time-indexed greedy policy and its values under the reward it was planned on.

    Attributes:
        policy: action per grid, step and cell ``[G, H, N, N]`` (int64; the terminal cell's entry is never used).
        values: ``V_t(s)`` ``[G, H, N, N]``.
    """

    policy: np.ndarray
    values: np.ndarray


def _cell_rewards(rewards: ArrayLike, dynamics: GridDynamics) -> np.ndarray:
    """``rewards [G, N, N]`` as float64 ``[G, N * N]``."""
    values = np.asarray(rewards, dtype=np.float64)
    size = dynamics.grid_size
    require(values.ndim == 3 and values.shape[1:] == (size, size), "rewards",
            f"an array [num_grids, {size}, {size}]", values.shape)
    return values.reshape(values.shape[0], -1)


def _backward(rewards: ArrayLike, dynamics: GridDynamics,
              step: Callable[[np.ndarray, int], np.ndarray]) -> np.ndarray:
    """``V_t = r + step(V_{t+1}[:, next], t)`` for ``t = H - 1 .. 0``, the terminal cell held at 0: ``[G, H, N, N]``.

    ``step`` turns the successor values ``[G, S, A]`` into the expected value of the next state ``[G, S]``.
    """
    cell_rewards = _cell_rewards(rewards, dynamics)
    next_cells, terminal = dynamics.next_cells(), dynamics.terminal_index
    values = np.zeros((cell_rewards.shape[0], dynamics.horizon, dynamics.num_cells))
    later = np.zeros_like(cell_rewards)  # V_H
    for t in reversed(range(dynamics.horizon)):
        values[:, t] = cell_rewards + step(later[:, next_cells], t)
        values[:, t, terminal] = 0.0  # the episode has ended there
        later = values[:, t]
    return values.reshape(-1, dynamics.horizon, dynamics.grid_size, dynamics.grid_size)


def value_iteration(rewards: ArrayLike, dynamics: GridDynamics) -> Plan:
    """The optimal time-indexed policy for cell rewards ``[G, N, N]``, and its values (ties go to the first action)."""
    size = dynamics.grid_size
    greedy = np.zeros((np.shape(rewards)[0], dynamics.horizon, dynamics.num_cells), dtype=np.int64)

    def best(successors: np.ndarray, t: int) -> np.ndarray:
        greedy[:, t] = successors.argmax(axis=-1)
        return successors.max(axis=-1)

    values = _backward(rewards, dynamics, best)
    return Plan(greedy.reshape(-1, dynamics.horizon, size, size), values)


def policy_values(policy: ArrayLike, rewards: ArrayLike, dynamics: GridDynamics) -> np.ndarray:
    """``V_t(s)`` ``[G, H, N, N]`` of a time-indexed policy ``[G, H, N, N]`` under cell rewards ``[G, N, N]``."""
    actions = np.asarray(policy)
    shape = (np.shape(rewards)[0], dynamics.horizon, dynamics.grid_size, dynamics.grid_size)
    require(actions.shape == shape, "policy", f"an array of shape {shape}", actions.shape)
    require(np.issubdtype(actions.dtype, np.integer) and bool(((actions >= 0) & (actions < len(MOVES))).all()),
            "policy", f"actions in 0..{len(MOVES) - 1}", "other values")
    actions = actions.reshape(shape[0], shape[1], -1)

    def follow(successors: np.ndarray, t: int) -> np.ndarray:
        return np.take_along_axis(successors, actions[:, t, :, None], axis=-1)[..., 0]

    return _backward(rewards, dynamics, follow)


def random_policy_values(rewards: ArrayLike, dynamics: GridDynamics) -> np.ndarray:
    """Exact ``V_t(s)`` ``[G, H, N, N]`` of the uniformly random policy under cell rewards ``[G, N, N]``."""
    return _backward(rewards, dynamics, lambda successors, t: successors.mean(axis=-1))


@dataclass(frozen=True)
class GridPlanResult:
    """Plans on a learned reward in ``G`` grids, scored by the true reward (values from the start cell).

    Attributes:
        optimal: the optimal true value ``[G]``.
        soft: true value of the plan on the learned (soft) reward ``[G]``.
        hard: true value of the plan on the hard reward ``[G]``, or None.
        random: true value of the uniformly random policy ``[G]``.
        seeds: the ``reset`` seed of each grid ``[G]``.
        seconds: wall time of scoring the cells and planning.
    """

    optimal: np.ndarray
    soft: np.ndarray
    hard: np.ndarray | None
    random: np.ndarray
    seeds: np.ndarray
    seconds: float

    def percent(self, values: np.ndarray) -> np.ndarray:
        """``100 * values / optimal`` per grid ``[G]`` (NaN where the optimal value is not positive)."""
        positive = self.optimal > 0
        return np.where(positive, 100.0 * values / np.where(positive, self.optimal, 1.0), np.nan)

    def per_grid(self) -> dict[str, list[float]]:
        """Every per-grid number as plain lists (for a results file): seeds, values and % of optimal value."""
        policies = {"soft": self.soft, "hard": self.hard, "random": self.random}
        columns = {"seed": self.seeds.tolist(), "optimal": self.optimal.tolist()}
        for name, values in policies.items():
            if values is not None:
                columns[name] = values.tolist()
                columns[f"pct_optimal/{name}"] = self.percent(values).tolist()
        return columns

    def summary(self) -> dict[str, float]:
        """Mean over grids of each policy's % of optimal true value (``pct_optimal/<policy>``), grids and seconds."""
        policies = {"soft": self.soft, "hard": self.hard, "random": self.random}
        result = {f"pct_optimal/{name}": float(np.nanmean(self.percent(values)))
                  for name, values in policies.items() if values is not None}
        return {**result, "grids": float(self.optimal.size), "seconds": self.seconds}


def score_cells(reward: ImageReward, images: np.ndarray, image_ids: np.ndarray) -> np.ndarray:
    """``reward`` of the image in each cell ``[G, N, N]``, each distinct image scored once in one batch."""
    unique, inverse = np.unique(image_ids, return_inverse=True)
    with torch.no_grad():
        scores = reward(torch.from_numpy(images[unique][:, None]))
    scores = torch.as_tensor(scores).detach().cpu().double().numpy()
    require(scores.shape == unique.shape, "reward", f"a callable returning one reward per image ({unique.size},)",
            scores.shape)
    return scores[inverse.reshape(image_ids.shape)]


def plan_on_learned_reward(
    reward: ImageReward,
    hard_reward: ImageReward | None = None,
    num_grids: int = 100,
    seed: int = 0,
    grid_size: int = 5,
    digits: Sequence[int] = tuple(range(10)),
    digit_rewards: Mapping[int, float] | None = None,
    max_steps: int = 50,
    images: np.ndarray | torch.Tensor | None = None,
    labels: np.ndarray | torch.Tensor | None = None,
    root: str | Path = "data",
    download: bool = True,
) -> GridPlanResult:
    """Plan on a learned reward in ``num_grids`` MNIST gridworlds and score the plans by the true digit reward.

    Grid ``g`` is the env's own ``reset(seed=seed + g)``, its cells filled from MNIST's *test* split (or from
    the ``images``/``labels`` pool). ``reward`` (and ``hard_reward``, when given) maps raw observations, uint8
    ``[B, 1, 28, 28]``, to rewards ``[B]``; each distinct cell image is scored once. The plan is the
    time-indexed greedy policy over the env's ``max_steps``; its true value is the exact expected return from
    the start cell.

    Raises:
        ConfigError: for a bad env setting (as the env raises it), ``num_grids < 1``, or a reward that does not
            return one value per image.
    """
    require_int_at_least(num_grids, "num_grids", 1)
    env = MNISTGridworldEnv(grid_size, digits, digit_rewards, max_steps, images, labels, root, train=False,
                            download=download)
    dynamics = GridDynamics.of(env)
    image_ids, starts, seeds = [], [], seed + np.arange(num_grids)
    for grid_seed in seeds:
        _, info = env.reset(seed=int(grid_seed))
        image_ids.append(env.grid_image_ids.copy())
        starts.append(info["position"])
    image_ids = np.stack(image_ids)
    grids, (rows, columns) = np.arange(num_grids), np.asarray(starts).T

    def at_start(values: np.ndarray) -> np.ndarray:
        return values[grids, 0, rows, columns]

    started = time.perf_counter()
    true_rewards = env.reward_table[env.labels[image_ids]]
    planned = {"soft": value_iteration(score_cells(reward, env.images, image_ids), dynamics).policy}
    if hard_reward is not None:
        planned["hard"] = value_iteration(score_cells(hard_reward, env.images, image_ids), dynamics).policy
    true_values = {name: at_start(policy_values(policy, true_rewards, dynamics)) for name, policy in planned.items()}
    optimal = at_start(value_iteration(true_rewards, dynamics).values)
    random = at_start(random_policy_values(true_rewards, dynamics))
    seconds = time.perf_counter() - started
    return GridPlanResult(optimal, true_values["soft"], true_values.get("hard"), random, seeds, seconds)
