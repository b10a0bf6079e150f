"""EPIC distance between reward functions (Gleave et al. 2021, "Quantifying Differences in Reward Functions").

Rewards here are functions of transitions ``(s, s')`` (actions play no part in our rewards).  Each
reward is first canonicalised, which removes potential shaping, then the two canonical rewards are
compared by the Pearson distance ``sqrt((1 - rho) / 2)`` over sampled transitions; positive affine
changes leave the distance at 0 and negation takes it to 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from ddt_lightning.checks import require, require_fraction
from ddt_lightning.metrics import pearson

# A reward of transitions: (states [N, *S], next_states [N, *S]) -> rewards [N].
TransitionReward = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class StateReward:
    """The transition reward ``R(s, s') = r(s)`` of a per-state reward ``r``; EPIC canonicalises it in closed form."""

    reward: Callable[[torch.Tensor], torch.Tensor]

    def __call__(self, states: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor:
        """``r(states)``: ``[N]``."""
        return self.reward(states)


def state_reward_as_transition(reward: Callable[[torch.Tensor], torch.Tensor]) -> StateReward:
    """Wrap a per-state reward ``r(s)`` as the transition reward ``R(s, s') = r(s)``."""
    return StateReward(reward)


def _mean_over_coverage(reward: TransitionReward, first: torch.Tensor, coverage: torch.Tensor,
                        chunk_size: int) -> torch.Tensor:
    """``mean_j R(first_i, coverage_j)`` for each row ``i`` of ``first``: ``[N]``."""
    means = []
    num_coverage = coverage.shape[0]
    for chunk in first.split(max(1, chunk_size // num_coverage)):
        repeated = chunk.repeat_interleave(num_coverage, dim=0)
        tiled = coverage.repeat(chunk.shape[0], *([1] * (coverage.dim() - 1)))
        values = reward(repeated, tiled)
        means.append(values.reshape(chunk.shape[0], num_coverage).double().mean(-1))
    return torch.cat(means)


@torch.no_grad()
def canonicalize(reward: TransitionReward, states: torch.Tensor, next_states: torch.Tensor,
                 coverage: torch.Tensor, gamma: float = 0.99, chunk_size: int = 1 << 20) -> torch.Tensor:
    """EPIC's canonical reward ``C(R)(s, s') = R(s, s') + E[gamma R(s', S') - R(s, S') - gamma R(S, S')]``: ``[N]``.

    ``S`` and ``S'`` are drawn independently from ``coverage [K, *S]``; using the same samples for
    both makes the shaping terms cancel exactly, not just in expectation.
    """
    require_fraction(gamma, "gamma")
    if isinstance(reward, StateReward):
        # R(s, s') = r(s) makes the definition collapse to gamma * (r(s') - E r): no pairwise means needed.
        return gamma * (reward.reward(next_states).double() - reward.reward(coverage).double().mean())
    value = reward(states, next_states).double()
    from_next = _mean_over_coverage(reward, next_states, coverage, chunk_size)
    from_state = _mean_over_coverage(reward, states, coverage, chunk_size)
    overall = _mean_over_coverage(reward, coverage, coverage, chunk_size).mean()
    return value + gamma * from_next - from_state - gamma * overall


def pearson_distance(x: torch.Tensor, y: torch.Tensor) -> float:
    """``sqrt((1 - rho) / 2)`` for the Pearson correlation ``rho`` of two vectors; 0 same, 1 opposite.

    NaN when either vector is constant (a constant reward has no direction to compare).
    """
    rho = pearson(x, y)
    return math.sqrt(max(0.0, (1.0 - rho) / 2.0)) if math.isfinite(rho) else float("nan")


def epic_distance(reward_a: TransitionReward, reward_b: TransitionReward, states: torch.Tensor,
                  next_states: torch.Tensor, coverage: torch.Tensor, gamma: float = 0.99) -> float:
    """EPIC distance of two transition rewards over transitions ``(states, next_states)`` ``[N, *S]``."""
    require(states.shape == next_states.shape, "next_states", f"of shape {tuple(states.shape)}",
            tuple(next_states.shape))
    canonical_a = canonicalize(reward_a, states, next_states, coverage, gamma)
    canonical_b = canonicalize(reward_b, states, next_states, coverage, gamma)
    return pearson_distance(canonical_a, canonical_b)
