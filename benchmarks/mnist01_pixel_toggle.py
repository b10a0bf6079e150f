"""MNIST {0, 1} depth 1: does the root's pixel-toggle heatmap match (mean '1' image - mean '0' image)?

Reads a checkpoint of ``ddt-lightning fit --config configs/mnist.yaml``, rebuilds its data module from the
checkpoint, computes the root's pixel-toggle map exactly as ``figures/pixel_toggle.png`` draws it (baseline =
mean training state, pixel on/off = the data's max/min) and prints its Pearson r with the difference of the mean
'1' and mean '0' training images.

    ddt-lightning fit --config configs/mnist.yaml
    python -m benchmarks.mnist01_pixel_toggle --ckpt mlruns/mnist/<run_id>/checkpoints/best-epoch=<k>.ckpt

The result is merged into ``benchmarks/results.json`` as the section ``mnist_pixel_toggle``.
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from benchmarks.results_store import RESULTS_PATH, command_line, write_section
from ddt_lightning.diagnostics import held_out_data
from ddt_lightning.diagnostics.node_maps import pixel_toggle_maps
from ddt_lightning.checkpoints import reward_net_from_checkpoint
from ddt_lightning.explain import datamodule_from
from ddt_lightning.metrics import pearson


def main(argv: list[str] | None = None) -> None:
    """Print the root toggle map's correlation with the mean-image difference, as JSON, and record it."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", required=True)
    parser.add_argument("--data", help="data section overriding the checkpoint's (as for `explain --data`)")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    args = parser.parse_args(argv)
    checkpoint = torch.load(args.ckpt, map_location="cpu", weights_only=True)
    tree = reward_net_from_checkpoint(checkpoint, args.ckpt)
    datamodule = datamodule_from(checkpoint, args.data)
    data = held_out_data(datamodule)
    train = data.trajectories.states[data.train_states]
    toggle = pixel_toggle_maps(tree, train.mean(0), on_value=float(train.max()), off_value=float(train.min()))[0]
    images, digits = data.trajectories.states, datamodule.state_labels
    training_images = datamodule.image_split == 0
    difference = (images[training_images & (digits == 1)].mean(0) - images[training_images & (digits == 0)].mean(0))
    r = pearson(toggle, difference.sum(0))
    result = {"root_toggle_vs_mean_difference_pearson": r, "abs_pearson": abs(r), "checkpoint": args.ckpt}
    print(json.dumps(result, indent=1))
    write_section("mnist_pixel_toggle", result, command_line("benchmarks.mnist01_pixel_toggle", argv), args.results)


if __name__ == "__main__":
    main()
