"""Trajectories stored once as tensors, and the snippet pairs that index into them."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ddt_lightning.checks import require, require_all, require_finite


def order_free_sum(values: torch.Tensor) -> torch.Tensor:
    """Sum over the last dim that is bit-equal for any order of the same values: ``[..., T] -> [...]``.

    Float addition is not associative, so snippets that earn the same rewards in another order can sum a rounding
    apart (0.3 + 0.7 + 1.1 against 0.3 + 1.1 + 0.7), and a tie would be labelled a preference. Sorted first, equal
    multisets add in one order (padding zeros add exactly, wherever they sort).
    """
    return values.sort(dim=-1).values.sum(dim=-1)


@dataclass(frozen=True)
class TrajectorySet:
    """Trajectories as indices into one table of states, so states are stored exactly once.

    Attributes:
        states: ``[S, *state_shape]`` float table of distinct states.
        state_index: ``[N, T]`` long; step ``t`` of trajectory ``n`` is ``states[state_index[n, t]]``.
            Entries past a trajectory's length are padding and point at state 0.
        lengths: ``[N]`` long, each trajectory's number of valid steps (``1 <= length <= T``).
        true_rewards: ``[N, T]`` per-step ground-truth reward (0 on padding), or ``None`` when unknown.
        feature_names: one name per input feature, for rules and figures.
    """

    states: torch.Tensor
    state_index: torch.Tensor
    lengths: torch.Tensor
    true_rewards: torch.Tensor | None = None
    feature_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        require(self.states.dim() >= 2, "states", "a tensor [S, *state_shape]", tuple(self.states.shape))
        require(self.state_index.dim() == 2, "state_index", "a tensor [N, T]", tuple(self.state_index.shape))
        num_trajectories, horizon = self.state_index.shape
        require(num_trajectories >= 1, "number of trajectories", ">= 1", num_trajectories)
        require(
            tuple(self.lengths.shape) == (num_trajectories,), "lengths", f"of shape ({num_trajectories},)",
            tuple(self.lengths.shape),
        )
        require(
            bool(((self.lengths >= 1) & (self.lengths <= horizon)).all()), "lengths", f"in [1, {horizon}]",
            self.lengths.tolist()[:10],
        )
        require(
            bool(((self.state_index >= 0) & (self.state_index < self.states.shape[0])).all()),
            "state_index", f"in [0, {self.states.shape[0]})", "out-of-range entries",
        )
        require_finite(self.states, "observations")
        if self.true_rewards is not None:
            require(
                tuple(self.true_rewards.shape) == (num_trajectories, horizon), "true_rewards",
                f"of shape ({num_trajectories}, {horizon})", tuple(self.true_rewards.shape),
            )
            require_finite(self.true_rewards, "true_rewards")
        if self.feature_names:
            require(
                len(self.feature_names) == self.input_dim, "feature_names", f"{self.input_dim} names",
                list(self.feature_names),
            )

    @classmethod
    def from_padded(
        cls,
        obs: torch.Tensor,
        lengths: torch.Tensor | None = None,
        true_rewards: torch.Tensor | None = None,
        feature_names: Sequence[str] = (),
    ) -> TrajectorySet:
        """Build from padded per-step observations ``[N, T, *state_shape]``."""
        require(obs.dim() >= 3, "obs", "an array [N, T, *state_shape]", tuple(obs.shape))
        num_trajectories, horizon = obs.shape[:2]
        if lengths is None:
            lengths = torch.full((num_trajectories,), horizon, dtype=torch.long)
        if true_rewards is not None:
            valid = torch.arange(horizon) < lengths.long()[:, None]
            true_rewards = torch.where(valid, true_rewards.float(), 0.0)
        return cls(
            states=obs.reshape(num_trajectories * horizon, *obs.shape[2:]).float(),
            state_index=torch.arange(num_trajectories * horizon).reshape(num_trajectories, horizon),
            lengths=lengths.long(),
            true_rewards=true_rewards,
            feature_names=tuple(feature_names),
        )

    @property
    def num_trajectories(self) -> int:
        """Number of trajectories ``N``."""
        return self.state_index.shape[0]

    @property
    def horizon(self) -> int:
        """Padded length ``T``."""
        return self.state_index.shape[1]

    @property
    def state_shape(self) -> tuple[int, ...]:
        """Shape of one state."""
        return tuple(self.states.shape[1:])

    @property
    def input_dim(self) -> int:
        """Number of features of one flattened state."""
        return int(torch.tensor(self.state_shape).prod())

    def snippet_steps(
        self, trajectory: torch.Tensor, start: torch.Tensor, length: torch.Tensor, max_length: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """State ids ``[..., max_length]`` and validity mask of snippets given by same-shaped index tensors."""
        steps, mask = self._snippet_positions(start, length, max_length)
        return self.state_index[trajectory[..., None], steps], mask

    def snippet_true_rewards(
        self, trajectory: torch.Tensor, start: torch.Tensor, length: torch.Tensor, max_length: int
    ) -> torch.Tensor:
        """True reward of each step of snippets ``[..., max_length]``, 0 past a snippet's length."""
        require(self.true_rewards is not None, "true_rewards", "known to label or score snippets", None)
        steps, mask = self._snippet_positions(start, length, max_length)
        return self.true_rewards[trajectory[..., None], steps] * mask

    def snippet_true_returns(self, trajectory: torch.Tensor, start: torch.Tensor, length: torch.Tensor) -> torch.Tensor:
        """Sum of true rewards over each snippet (same shape as the index tensors), the same for any step order."""
        max_length = int(length.max()) if length.numel() else 0
        return order_free_sum(self.snippet_true_rewards(trajectory, start, length, max_length))

    def _snippet_positions(
        self, start: torch.Tensor, length: torch.Tensor, max_length: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Step positions ``[..., max_length]`` (padding clamped in range) and their validity mask."""
        offsets = torch.arange(max_length, device=start.device)
        mask = offsets < length[..., None]
        return (start[..., None] + offsets).clamp_max(self.horizon - 1), mask

    def padded_obs(self) -> torch.Tensor:
        """Per-step observations ``[N, T, *state_shape]`` (a copy; for export)."""
        return self.states[self.state_index]


@dataclass(frozen=True)
class PreferencePairs:
    """Pairs of snippets with preference labels; every field indexes into a :class:`TrajectorySet`.

    Attributes:
        trajectory: ``[M, 2]`` long, the trajectory of each side.
        start: ``[M, 2]`` long, the first step of each side's snippet.
        length: ``[M, 2]`` long, each side's snippet length.
        labels: ``[M]`` float in [0, 1], the probability that side 0 is preferred (0.5 is a tie).
    """

    trajectory: torch.Tensor
    start: torch.Tensor
    length: torch.Tensor
    labels: torch.Tensor

    def __post_init__(self) -> None:
        num_pairs = self.labels.shape[0] if self.labels.dim() == 1 else -1
        require(self.labels.dim() == 1, "labels", "a vector [M]", tuple(self.labels.shape))
        for name in ("trajectory", "start", "length"):
            shape = tuple(getattr(self, name).shape)
            require(shape == (num_pairs, 2), name, f"of shape ({num_pairs}, 2)", shape)
        require_finite(self.labels, "labels")
        require_all((self.labels >= 0) & (self.labels <= 1), self.labels, "labels", "in [0, 1]")

    def __len__(self) -> int:
        return self.labels.shape[0]

    @property
    def max_length(self) -> int:
        """Longest snippet on either side (the padded batch length)."""
        return int(self.length.max()) if len(self) else 0

    @classmethod
    def concat(cls, parts: Sequence[PreferencePairs]) -> PreferencePairs:
        """The pairs of every part, in order."""
        return cls(*(torch.cat([getattr(part, name) for part in parts])
                     for name in ("trajectory", "start", "length", "labels")))

    def select(self, keep: torch.Tensor) -> PreferencePairs:
        """The pairs at a boolean mask or index tensor."""
        return PreferencePairs(self.trajectory[keep], self.start[keep], self.length[keep], self.labels[keep])

    def check_within(self, trajectories: TrajectorySet) -> None:
        """Raise unless every snippet lies inside its trajectory's valid steps."""
        n = trajectories.num_trajectories
        require_all((self.trajectory >= 0) & (self.trajectory < n), self.trajectory, "pairs",
                    f"trajectory ids in [0, {n})")
        require(bool((self.start >= 0).all() & (self.length >= 1).all()), "snippets", "start >= 0 and length >= 1",
                "negative starts or empty snippets")
        ends = self.start + self.length
        require(
            bool((ends <= trajectories.lengths[self.trajectory]).all()), "snippets",
            "inside their trajectory's length", "snippets running past the end",
        )
