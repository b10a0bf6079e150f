"""MNIST {0, 1} depth 1: does the root's pixel-toggle heatmap match (mean '1' image - mean '0' image)?

    python -m benchmarks.mnist01_pixel_toggle [--ckpt CKPT]

Without ``--ckpt`` it first fits ``configs/mnist.yaml`` (CPU) in a fresh working folder, as a user runs it. Then it
rebuilds the checkpoint's data module, computes the root's pixel-toggle map exactly as ``figures/pixel_toggle.png``
draws it (baseline = mean training state, pixel on/off = the data's max/min) and prints its Pearson r with the
difference of the mean '1' and mean '0' training images, against the target |r| >= 0.8 (exit 1 when missed).

The result is merged into ``benchmarks/results.json`` as the section ``mnist_pixel_toggle``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from benchmarks.policy_cartpole import fit_reward
from benchmarks.policy_mnist import mnist_root
from benchmarks.results_store import RESULTS_PATH, command_line, write_section
from ddt_lightning.diagnostics import held_out_data
from ddt_lightning.diagnostics.node_maps import pixel_toggle_maps
from ddt_lightning.checkpoints import load_checkpoint, reward_net_from_checkpoint
from ddt_lightning.checks import ConfigError
from ddt_lightning.explain import datamodule_from
from ddt_lightning.metrics import pearson


FIT_CONFIG = "configs/mnist.yaml"
TARGET = 0.8


def root_toggle_pearson(ckpt: str, data: str | None) -> float:
    """Pearson r of the checkpoint's root pixel-toggle map and the mean '1' minus mean '0' training image."""
    checkpoint = load_checkpoint(ckpt, "--ckpt")
    tree = reward_net_from_checkpoint(checkpoint, ckpt)
    datamodule = datamodule_from(checkpoint, data)
    held_out = held_out_data(datamodule)
    train = held_out.trajectories.states[held_out.train_states]
    toggle = pixel_toggle_maps(tree, train.mean(0), on_value=float(train.max()), off_value=float(train.min()))[0]
    images, digits = held_out.trajectories.states, datamodule.state_labels
    training_images = datamodule.image_split == 0
    difference = (images[training_images & (digits == 1)].mean(0) - images[training_images & (digits == 0)].mean(0))
    return pearson(toggle, difference.sum(0))


def main(argv: list[str] | None = None) -> int:
    """Fit (unless given the checkpoint), print the correlation as JSON beside its target, and record it."""
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ckpt", help=f"a checkpoint of `ddt-lightning fit --config {FIT_CONFIG}` (default: fit one)")
    parser.add_argument("--data", help="data section overriding the checkpoint's (as for `explain --data`)")
    parser.add_argument("--workdir", help="working folder of the fit (default: a fresh temporary one)")
    parser.add_argument("--results", default=str(RESULTS_PATH), help="results file to merge the section into")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as temporary:
        workdir = Path(args.workdir or temporary).resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        ckpt = Path(args.ckpt).resolve() if args.ckpt else \
            fit_reward(FIT_CONFIG, workdir, [f"--data.init_args.root={mnist_root(FIT_CONFIG)}"])
        try:
            r = root_toggle_pearson(str(ckpt), args.data)
        except ConfigError as error:  # a --ckpt that is not a reward checkpoint, say: one line, as the commands do
            print(f"error: {error}", file=sys.stderr)
            return 2
    met = abs(r) >= TARGET
    # A fit of its own in a temporary folder leaves no checkpoint to name afterwards.
    kept = args.ckpt or args.workdir
    result = {"root_toggle_vs_mean_difference_pearson": r, "abs_pearson": abs(r),
              "checkpoint": str(ckpt) if kept else None, "fitted_here": not args.ckpt,
              "fit_config": None if args.ckpt else FIT_CONFIG}
    print(json.dumps(result, indent=1))
    print(f"|r| {abs(r):.3f} (target >= {TARGET}): {'met' if met else 'MISSED'}")
    write_section("mnist_pixel_toggle", result, command_line("benchmarks.mnist01_pixel_toggle", argv), args.results)
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
