"""The affine map of all tree nodes at once, ``x @ weight.T + bias``, with a faster weight gradient.

``nn.Linear`` always forms the weight gradient as ``grad.T @ x``, a ``[nodes, D]`` product. When the input size
D is much smaller than the node count (CartPole: D = 2 against a depth-10 tree's 1,023 nodes), that output is a
few columns wide and BLAS runs it about 10x slower than ``(x.T @ grad).T``, the same numbers as a ``[D, nodes]``
product. :class:`NodeAffine` takes whichever of the two has the wider output; values and gradients are
``nn.functional.linear``'s.
"""

from __future__ import annotations

from typing import Any

import torch


class NodeAffine(torch.autograd.Function):
    """``x [N, D] @ weight [M, D].T + bias [M] -> [N, M]``, with the weight gradient taken in its wide orientation."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        """The affine map, as ``torch.addmm``."""
        ctx.save_for_backward(x, weight)
        return torch.addmm(bias, x, weight.t())

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor, torch.Tensor]:
        """Gradients of ``x`` (only when needed), ``weight`` and ``bias``."""
        x, weight = ctx.saved_tensors
        grad_x = grad @ weight if ctx.needs_input_grad[0] else None
        # Same numbers either way; the product with the wider output runs faster.
        grad_weight = grad.t() @ x if weight.shape[0] <= weight.shape[1] else (x.t() @ grad).t()
        return grad_x, grad_weight, grad.sum(0)


def node_affine(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``nn.functional.linear(x, weight, bias)`` for ``x [N, D]``, through :class:`NodeAffine`: ``-> [N, M]``."""
    if torch.jit.is_tracing():
        # A trace records a custom Function as a Python call, which TorchScript cannot save; its forward is this.
        return torch.addmm(bias, x, weight.t())
    return NodeAffine.apply(x, weight, bias)
