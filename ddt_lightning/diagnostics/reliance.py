"""Feature reliance: each feature's share of a reward's sensitivity, and the findings worth saying in words."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from ddt_lightning.checks import require, require_positive

# A per-state reward: states [N, D] -> rewards [N].
StateReward = Callable[[torch.Tensor], torch.Tensor]


def _normalised(sensitivity: torch.Tensor) -> torch.Tensor:
    total = float(sensitivity.sum())
    return sensitivity / total if total > 0 else torch.full_like(sensitivity, 1.0 / sensitivity.numel())


def feature_reliance(reward: StateReward, states: torch.Tensor, spread: torch.Tensor,
                     finite_difference: float | None = None) -> torch.Tensor:
    """Share of each feature in ``mean |dr/dx_f| * spread_f`` over ``states [N, D]``: ``[D]``, summing to 1.

    With ``finite_difference`` the derivative is the central difference with step
    ``finite_difference * spread_f`` (for rewards that are steps, like most true rewards);
    otherwise it is autograd's.  A reward flat everywhere gets equal shares.
    """
    require(states.dim() == 2, "states", "a tensor [N, D]", tuple(states.shape))
    spread = spread.to(states.dtype).flatten()
    if finite_difference is None:
        inputs = states.detach().clone().requires_grad_(True)
        with torch.enable_grad():
            (gradient,) = torch.autograd.grad(reward(inputs).sum(), inputs)
        slopes = gradient.abs().mean(0)
    else:
        require_positive(finite_difference, "finite_difference")
        slopes = torch.zeros(states.shape[1], dtype=torch.float64)
        with torch.no_grad():
            for feature in range(states.shape[1]):
                step = float(finite_difference * spread[feature])
                if step <= 0:
                    continue
                offset = torch.zeros_like(states[0])
                offset[feature] = step
                difference = reward(states + offset).double() - reward(states - offset).double()
                slopes[feature] = (difference.abs() / (2 * step)).mean()
    return _normalised(slopes.double() * spread.double())


def reliance_findings(feature_names: Sequence[str], learned: torch.Tensor, true: torch.Tensor | None,
                      clear_share: float = 0.05, ratio: float = 3.0) -> list[str]:
    """Sentences about what the learned reward relies on, and where it departs from the true reward.

    A feature "carries a clear share" at ``clear_share`` or more; a share is "much smaller" when it
    is at least ``ratio`` times smaller.
    """
    findings = []
    top = int(learned.argmax())
    findings.append(f"The learned reward relies most on {feature_names[top]} (share {float(learned[top]):.2f}).")
    for feature, name in enumerate(feature_names):
        if feature != top and float(learned[feature]) * ratio <= float(learned[top]):
            times = float(learned[top]) / max(float(learned[feature]), 1e-12)
            findings.append(
                f"It largely ignores {name} (share {float(learned[feature]):.2f}, "
                f"{times:.1f}x less than {feature_names[top]})."
            )
    if true is None:
        return findings
    for feature, name in enumerate(feature_names):
        learned_share, true_share = float(learned[feature]), float(true[feature])
        if true_share >= clear_share and learned_share * ratio <= true_share:
            findings.append(
                f"The learned reward ignores {name}, which the true reward uses "
                f"(share {learned_share:.2f} against {true_share:.2f})."
            )
        elif learned_share >= clear_share and true_share * ratio <= learned_share:
            findings.append(
                f"The learned reward uses {name}, which the true reward barely uses on these states "
                f"(share {learned_share:.2f} against {true_share:.2f})."
            )
    return findings
