"""What each internal node responds to: pixel-toggle and weight maps for images, routing grids for low-dim inputs."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ddt_lightning.checks import require
from ddt_lightning.tree import SoftDecisionTree


@torch.no_grad()
def pixel_toggle_maps(tree: SoftDecisionTree, baseline: torch.Tensor, on_value: float = 1.0,
                      off_value: float = 0.0) -> torch.Tensor:
    """Per node, P(left) with each pixel on minus with it off, on ``baseline [C, H, W]``: ``[num_internal, H, W]``.

    A pixel is all ``C`` channels at one position; the rest of the image stays at the baseline.
    """
    require(baseline.dim() == 3, "baseline", "an image [C, H, W]", tuple(baseline.shape))
    channels, height, width = baseline.shape
    pixels = height * width
    # One image per pixel: the baseline with that pixel's channels set to the on (off) value.
    toggle = torch.eye(pixels, dtype=torch.bool).reshape(pixels, 1, height, width).expand(-1, channels, -1, -1)
    images = baseline.expand(pixels, -1, -1, -1)
    on = torch.where(toggle, torch.tensor(on_value, dtype=baseline.dtype), images)
    off = torch.where(toggle, torch.tensor(off_value, dtype=baseline.dtype), images)
    difference = tree.routing_probs(on.flatten(1)) - tree.routing_probs(off.flatten(1))  # [pixels, nodes]
    return difference.T.reshape(tree.num_internal, height, width)


@torch.no_grad()
def node_prototypes(tree: SoftDecisionTree, states: torch.Tensor, count: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
    """Per node, the ``count`` states (rows of ``states [N, ...]``) that reach it with the most mass and go most surely
    left, and the ``count`` that go most surely right: two index tensors ``[num_internal, count]``.

    A state's left score at node ``i`` is its path mass there times P(left); its right score, times P(right).
    """
    flat = states.reshape(states.shape[0], -1)
    reach = tree.node_reach(tree.path_probs(flat))
    left = tree.routing_probs(flat)
    count = min(count, flat.shape[0])
    return (reach * left).topk(count, dim=0).indices.T, (reach * (1 - left)).topk(count, dim=0).indices.T


@torch.no_grad()
def boundary_pixel_toggle_maps(tree: SoftDecisionTree, images: torch.Tensor, on_value: float = 1.0,
                               off_value: float = 0.0, count: int = 8) -> torch.Tensor:
    """Per node, the pixel-toggle map averaged over the ``count`` images ``[N, C, H, W]`` that reach it with the most
    mass and sit nearest its decision boundary: ``[num_internal, H, W]``.

    A state's score at node ``i`` is its path mass there times ``p (1 - p)`` of its routing: saturated states
    (p near 0 or 1) give no signal to a toggle, so they are not the base.
    """
    require(images.dim() == 4, "images", "a tensor [N, C, H, W]", tuple(images.shape))
    flat = images.flatten(1)
    reach = tree.node_reach(tree.path_probs(flat))
    left = tree.routing_probs(flat)
    bases = (reach * left * (1 - left)).topk(min(count, flat.shape[0]), dim=0).indices.T  # [num_internal, count]
    maps = [torch.stack([pixel_toggle_maps(tree, images[base], on_value, off_value)[node] for base in bases[node]])
            .mean(0) for node in range(tree.num_internal)]
    return torch.stack(maps)


def weight_maps(tree: SoftDecisionTree, state_shape: Sequence[int]) -> torch.Tensor:
    """Each node's weights laid out as the image, summed over channels: ``[num_internal, H, W]``."""
    require(len(state_shape) == 3, "state_shape", "an image shape (C, H, W)", tuple(state_shape))
    return tree.nodes.weight.detach().reshape(tree.num_internal, *state_shape).sum(1)


def require_map_features(features: Sequence[int], num_features: int, arg: str = "map_features") -> None:
    """Require the two features of a 2-D map: different indices in ``[0, num_features)``.

    The same feature twice would draw the second axis over the first. Negative indices are refused although
    indexing would take them: ``-1`` and ``D - 1`` would be two spellings of one feature, and one range is simpler to
    state.
    """
    features = list(features)
    require(len(features) == 2 and all(isinstance(f, int) and not isinstance(f, bool) and 0 <= f < num_features
                                       for f in features) and features[0] != features[1],
            arg, f"two different feature indices in [0, {num_features})", features)


def feature_grid(states: torch.Tensor, features: tuple[int, int], resolution: int = 100,
                 margin: float = 0.05, window: tuple[float, float, float, float] | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A grid over two features spanning the range ``states [N, D]`` covers (or ``window``: x low, x high, y low,
    y high), the rest at their median.

    Returns the grid axes ``[resolution]`` for each feature and the grid states ``[resolution, resolution, D]``
    (row = second feature, column = first).
    """
    require(states.dim() == 2 and states.shape[1] >= 2, "states", "a tensor [N, D] with D >= 2",
            tuple(states.shape))
    first, second = features
    axes = []
    for index, feature in enumerate((first, second)):
        if window is not None:
            axes.append(torch.linspace(window[2 * index], window[2 * index + 1], resolution, dtype=states.dtype))
            continue
        low, high = float(states[:, feature].min()), float(states[:, feature].max())
        pad = margin * (high - low) if high > low else 0.5
        axes.append(torch.linspace(low - pad, high + pad, resolution, dtype=states.dtype))
    grid = states.median(0).values.expand(resolution, resolution, -1).clone()
    grid[..., first] = axes[0][None, :]
    grid[..., second] = axes[1][:, None]
    return axes[0], axes[1], grid


@torch.no_grad()
def routing_grids(tree: SoftDecisionTree, grid: torch.Tensor) -> torch.Tensor:
    """P(left) of each node over grid states ``[R1, R2, D]``: ``[num_internal, R1, R2]``."""
    return tree.routing_probs(grid).permute(2, 0, 1)
