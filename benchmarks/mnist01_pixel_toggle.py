"""MNIST {0, 1} depth-1 tree: does the root's pixel-toggle heatmap match (mean '1' image - mean '0' image)?

Until the MNIST datamodule (issue 3) lands, this script builds MNIST preference data itself:
trajectories of ``--length`` random '0'/'1' training images, true reward = the digit, deterministic
Bradley-Terry labels from the summed digits.  It trains a depth-1 tree with Lightning, writes every
diagnostic to ``--out`` and prints the Pearson r between the root's pixel-toggle map and the
mean-image difference.

    python benchmarks/mnist01_pixel_toggle.py --root ../shared/data --out mnist01_diagnostics
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import lightning.pytorch as pl
import torch
from torchvision.datasets import MNIST

from ddt_lightning.data.datamodules import PreferenceDataModule, split_trajectories
from ddt_lightning.data.pairs import sample_preference_pairs
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.diagnostics.node_maps import pixel_toggle_maps
from ddt_lightning.diagnostics.outputs import write_diagnostics
from ddt_lightning.metrics import pearson
from ddt_lightning.module import DDTRewardModel


class MnistZeroOne(PreferenceDataModule):
    """Preferences over trajectories of MNIST '0'/'1' training images; the true reward of an image is its digit."""

    def __init__(self, root: str, images_per_digit: int, num_trajectories: int, length: int, num_pairs: int,
                 seed: int) -> None:
        super().__init__(batch_size=64, eval_batch_size=512)
        mnist = MNIST(root, train=True, download=False)
        generator = torch.Generator().manual_seed(seed)
        picked = []
        for digit in (0, 1):
            ids = torch.nonzero(mnist.targets == digit).flatten()
            picked.append(ids[torch.randperm(ids.numel(), generator=generator)[:images_per_digit]])
        ids = torch.cat(picked)
        self.images = mnist.data[ids].float().div(255.0)[:, None]  # [S, 1, 28, 28] in [0, 1]
        self.digits = mnist.targets[ids]
        self.settings = (num_trajectories, length, num_pairs, seed)

    @property
    def state_labels(self) -> torch.Tensor:
        """The digit of each image."""
        return self.digits

    def build(self) -> tuple[TrajectorySet, PreferencePairs, torch.Tensor]:
        """Random image trajectories, labelled pairs in each split, and the split codes."""
        num_trajectories, length, num_pairs, seed = self.settings
        generator = torch.Generator().manual_seed(seed)
        state_index = torch.randint(0, self.images.shape[0], (num_trajectories, length), generator=generator)
        trajectories = TrajectorySet(self.images, state_index, torch.full((num_trajectories,), length),
                                     self.digits[state_index].float(), tuple(f"pixel_{i}" for i in range(784)))
        split = split_trajectories(num_trajectories, 0.2, 0.2, seed)
        counts = {0: num_pairs, 1: num_pairs // 4, 2: num_pairs // 4}
        pairs = [sample_preference_pairs(trajectories, torch.nonzero(split == code).flatten(), counts[code], None,
                                         generator=generator, split_name=name)
                 for code, name in ((0, "train"), (1, "val"), (2, "test"))]
        merged = PreferencePairs(*(torch.cat([getattr(p, f) for p in pairs]) for f in
                                   ("trajectory", "start", "length", "labels")))
        return trajectories, merged, split


def main() -> None:
    """Train, write the diagnostics, and print the root map's correlation with the mean-image difference."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True, help="folder holding MNIST/raw")
    parser.add_argument("--out", default="mnist01_diagnostics")
    parser.add_argument("--images-per-digit", type=int, default=2000)
    parser.add_argument("--trajectories", type=int, default=300)
    parser.add_argument("--length", type=int, default=5)
    parser.add_argument("--pairs", type=int, default=2000)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--weight-decay", type=float, default=1e-2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    pl.seed_everything(args.seed)
    datamodule = MnistZeroOne(args.root, args.images_per_digit, args.trajectories, args.length, args.pairs, args.seed)
    model = DDTRewardModel(input_dim=784, depth=1, lr=args.lr, weight_decay=args.weight_decay)
    trainer = pl.Trainer(max_epochs=args.epochs, accelerator="cpu", logger=False, enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False, deterministic=True)
    trainer.fit(model, datamodule=datamodule)
    diagnostics = write_diagnostics(model.tree, datamodule, args.out)
    images, digits = datamodule.images, datamodule.digits
    train_states = datamodule.trajectories.state_index[datamodule.split_trajectory_ids("train")].flatten()
    baseline = images[train_states].mean(0)
    toggle = pixel_toggle_maps(model.tree, baseline, on_value=1.0, off_value=0.0)[0]
    difference = images[digits == 1].mean(0)[0] - images[digits == 0].mean(0)[0]
    result = {"root_toggle_vs_mean_difference_pearson": pearson(toggle, difference),
              "test_pref_acc": diagnostics.report["pref_acc"], "epic_distance": diagnostics.report.get("epic_distance"),
              "settings": vars(args)}
    Path(args.out, "mnist01_result.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
