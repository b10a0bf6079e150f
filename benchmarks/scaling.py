"""Scaling benchmark: training time per epoch against the number of pairs and against tree depth."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import torch

from benchmarks.training import THROUGHPUT_ARGS, train_config


def growth_exponent(sizes: Sequence[float], seconds: Sequence[float]) -> float:
    """Least-squares slope of ``log(seconds)`` against ``log(sizes)``: time grows as ``size^slope``."""
    x = torch.tensor([math.log(s) for s in sizes], dtype=torch.float64)
    y = torch.tensor([math.log(t) for t in seconds], dtype=torch.float64)
    x_centred = x - x.mean()
    return float((x_centred * (y - y.mean())).sum() / (x_centred**2).sum())


def epoch_seconds(config: str | Path, extra_args: Sequence[str]) -> float:
    """Median steady-state training seconds per epoch of the config with ``extra_args``."""
    summary, _, _ = train_config(config, [*THROUGHPUT_ARGS, *extra_args])
    return summary["train_epoch_seconds"]


def run_scaling(config: str | Path, quick: bool) -> dict:
    """Epoch time at 1k/4k/16k pairs (config depth) and at several depths (4k pairs), with fitted exponents."""
    pair_counts = (1000, 4000) if quick else (1000, 4000, 16000)
    depths = (1, 4) if quick else (1, 2, 4, 6, 8)
    pair_args = "--data.init_args.num_train_pairs={}"
    by_pairs = [{"pairs": n, "epoch_seconds": epoch_seconds(config, [pair_args.format(n)])} for n in pair_counts]
    by_depth = [
        {"depth": d, "epoch_seconds": epoch_seconds(config, [pair_args.format(4000), f"--model.reward_net.init_args.depth={d}"])}
        for d in depths
    ]
    return {
        "config": str(config),
        "by_pairs": by_pairs,
        "pairs_exponent": growth_exponent([r["pairs"] for r in by_pairs], [r["epoch_seconds"] for r in by_pairs]),
        "by_depth": by_depth,
        # Per level, not per leaf: the node count doubles with depth, the work per state grows ~linearly until
        # the per-op overhead stops dominating.
        "depth_exponent_in_leaves": growth_exponent(
            [2 ** r["depth"] for r in by_depth], [r["epoch_seconds"] for r in by_depth]
        ),
    }
