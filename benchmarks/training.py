"""Training benchmark: pairs/s, time to ``val/pref_acc >= 0.95``, the data/compute split, and batch size 1.

The model, data and trainer settings come from a config file (``configs/cartpole.yaml``), read through the
project's own CLI, so the benchmark trains exactly what ``ddt-lightning fit --config`` would train, progress bar
and checkpointing included; only the logger is off (no MLflow run is written), checkpoints go to a temporary
folder and the progress bar draws into a buffer.
"""

from __future__ import annotations

import contextlib
import copy
import itertools
import io
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import Callback
from torch.utils.data import DataLoader, Dataset

from benchmarks.timing import median_seconds
from ddt_lightning.cli import DDTLightningCLI
from ddt_lightning.data.batches import PairBatches
from ddt_lightning.data import PreferenceDataModule
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.preference import preference_loss
from ddt_lightning.reward_nets import build_reward_net
from ddt_lightning.threads import TorchThreads

TARGET_ACCURACY = 0.95


class TrainingClock(Callback):
    """Records, from the start of training, each epoch's training and validation time and ``val/pref_acc``."""

    def __init__(self) -> None:
        self.train_start = 0.0
        self.epoch_start = 0.0
        self.validation_start = 0.0
        self.validation_seconds = 0.0
        self.train_epoch_seconds: list[float] = []
        self.accuracy_at: list[tuple[float, float]] = []  # (seconds since train start, val/pref_acc)

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.train_start = time.perf_counter()

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.epoch_start = time.perf_counter()
        self.validation_seconds = 0.0

    def on_validation_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self.validation_start = time.perf_counter()

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        now = time.perf_counter()
        self.validation_seconds += now - self.validation_start
        if not trainer.sanity_checking and "val/pref_acc" in trainer.callback_metrics:
            self.accuracy_at.append((now - self.train_start, float(trainer.callback_metrics["val/pref_acc"])))

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        # Validation runs inside the epoch; leave it out of the training time.
        self.train_epoch_seconds.append(time.perf_counter() - self.epoch_start - self.validation_seconds)

    def epochs_to(self, accuracy: float) -> int | None:
        """Number of epochs trained when validation first reached ``accuracy``."""
        return next((epoch + 1 for epoch, (_, value) in enumerate(self.accuracy_at) if value >= accuracy), None)

    def seconds_to(self, accuracy: float) -> float | None:
        """Seconds from the start of training to the first validation at or above ``accuracy``."""
        return next((seconds for seconds, value in self.accuracy_at if value >= accuracy), None)


def build_from_config(config: str | Path, workdir: str | Path, extra_args: Sequence[str] = ()) -> DDTLightningCLI:
    """The config's model, datamodule and trainer, instantiated but not run; no logger, checkpoints in ``workdir``.

    The trainer runs on the CPU unless ``extra_args`` say otherwise (the configs' accelerator is ``auto``).
    """
    args = ["--config", str(config), "--trainer.logger=false", f"--trainer.default_root_dir={workdir}",
            "--trainer.accelerator=cpu", *extra_args]
    argv, sys.argv = sys.argv, sys.argv[:1]  # the benchmark's own flags are not the CLI's
    try:
        return DDTLightningCLI(
            DDTRewardModel, PreferenceDataModule, subclass_mode_data=True, save_config_callback=None, args=args,
            run=False, auto_configure_optimizers=False,
        )
    finally:
        sys.argv = argv


def config_threads(cli: DDTLightningCLI) -> int:
    """The thread count the config's :class:`TorchThreads` callback sets (torch's current count without one)."""
    for callback in cli.trainer.callbacks:
        if isinstance(callback, TorchThreads):
            return callback.num_threads
    return torch.get_num_threads()


@contextlib.contextmanager
def torch_threads(num_threads: int) -> Iterator[None]:
    """Run the block with ``num_threads`` intra-op threads."""
    previous = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def train_config(config: str | Path, extra_args: Sequence[str] = ()) -> tuple[dict, TrainingClock, DDTLightningCLI]:
    """Fit the config once; returns its summary, the clock (per-epoch times, accuracy against time) and the CLI."""
    with tempfile.TemporaryDirectory() as workdir:
        cli = build_from_config(config, workdir, extra_args)
        cli.datamodule.setup("fit")  # data generation or cache loading is not training time
        clock = TrainingClock()
        cli.trainer.callbacks.insert(0, clock)  # first: its epoch end comes before checkpoint saving
        with contextlib.redirect_stdout(io.StringIO()):  # the config's progress bar still renders, off screen
            cli.trainer.fit(cli.model, datamodule=cli.datamodule)
    num_pairs = len(cli.datamodule.split_pairs("train"))
    steady = clock.train_epoch_seconds[1:] or clock.train_epoch_seconds  # epoch 0 pays the warm-up
    epoch_seconds = statistics.median(steady)
    summary = {
        "train_pairs": num_pairs,
        "batch_size": cli.datamodule.batch_size,
        "threads": config_threads(cli),
        "epochs": len(clock.train_epoch_seconds),
        "train_epoch_seconds": epoch_seconds,
        "pairs_per_s": num_pairs / epoch_seconds,
        "seconds_to_val_acc_0.95": clock.seconds_to(TARGET_ACCURACY),
        "epochs_to_val_acc_0.95": clock.epochs_to(TARGET_ACCURACY),
        "best_val_pref_acc": max((a for _, a in clock.accuracy_at), default=None),
    }
    return summary, clock, cli


THROUGHPUT_ARGS = ("--trainer.limit_val_batches=0", "--trainer.num_sanity_val_steps=0", "--trainer.max_epochs=3")


def lightning_pairs_per_s(config: str | Path, extra_args: Sequence[str] = ()) -> float:
    """Steady-state training pairs/s of the config through Lightning (3 epochs, no validation, epoch 0 dropped)."""
    summary, _, _ = train_config(config, [*THROUGHPUT_ARGS, *extra_args])
    return summary["pairs_per_s"]


def step_split(cli: DDTLightningCLI, repeats: int) -> dict:
    """Seconds per epoch of the data path alone (batch assembly and gather) and of model compute alone."""
    loader = cli.datamodule.train_dataloader()

    def gather_epoch() -> list:
        return list(loader)

    data_seconds = median_seconds(gather_epoch, repeats)
    batches = gather_epoch()
    model = copy.deepcopy(cli.model)
    optimizer = model.configure_optimizers()

    def compute_epoch() -> None:
        for batch in batches:
            loss = preference_loss(model.reward_net, batch, model.hparams.balance_penalty)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

    compute_seconds = median_seconds(compute_epoch, repeats)
    return {"data_seconds_per_epoch": data_seconds, "compute_seconds_per_epoch": compute_seconds}


class PerItemPairs(Dataset):
    """One pair per ``__getitem__``, as public DDT code serves them (then collated by the DataLoader)."""

    def __init__(self, pairs: PairBatches) -> None:
        self.pairs = pairs

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {key: value[0] for key, value in self.pairs[[index]].items()}


def batch_size_one_pairs_per_s(
    cli: DDTLightningCLI, num_pairs: int, per_item_loader: bool, seed: int = 0, max_seconds: float = 5.0
) -> float:
    """Pairs/s of the public-code style: a plain loop, one pair per optimizer step, no Lightning.

    With ``per_item_loader`` the pairs come through a ``DataLoader(batch_size=1, shuffle=True)`` over
    :class:`PerItemPairs` (per-item ``__getitem__`` plus default collate, the usual public data path);
    without it, straight from this project's whole-batch gather, which isolates the effect of batching.
    The model, optimizer and data are the config's. Stops after ``num_pairs`` pairs or ``max_seconds``.
    """
    pairs = PairBatches(cli.datamodule.trajectories, cli.datamodule.split_pairs("train"))
    hparams = dict(cli.model.hparams)
    model = DDTRewardModel(build_reward_net(hparams.pop("reward_net")), **hparams)  # freshly initialised
    optimizer = model.configure_optimizers()
    generator = torch.Generator().manual_seed(seed)
    if per_item_loader:
        batches = itertools.islice(DataLoader(PerItemPairs(pairs), batch_size=1, shuffle=True, generator=generator),
                                   num_pairs)
    else:
        order = torch.randperm(len(pairs), generator=generator)[:num_pairs].tolist()
        batches = (pairs[[index]] for index in order)
    start = time.perf_counter()
    count = 0
    for batch in batches:
        # The objective training_step computes, balance penalty included.
        loss = preference_loss(model.reward_net, batch, model.hparams.balance_penalty)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        count += 1
        if time.perf_counter() - start > max_seconds:
            break
    return count / (time.perf_counter() - start)


def run_training(config: str | Path, quick: bool) -> dict:
    """Time-to-accuracy, then interleaved rounds of Lightning pairs/s against batch size 1, and the step split."""
    epochs = ["--trainer.max_epochs=12"] if quick else []  # CartPole passes 0.95 by epoch ~9
    summary, clock, cli = train_config(config, epochs)
    rounds, reference_pairs = (1, 150) if quick else (3, 600)
    threads = config_threads(cli)
    ours, reference, reference_gather = [], [], []
    for _ in range(rounds):
        # Alternate them so a change in machine load hits all alike.
        ours.append(lightning_pairs_per_s(config))
        with torch_threads(threads):
            reference.append(batch_size_one_pairs_per_s(cli, reference_pairs, per_item_loader=True))
            reference_gather.append(batch_size_one_pairs_per_s(cli, reference_pairs, per_item_loader=False))
    with torch_threads(threads):
        split = step_split(cli, repeats=3 if quick else 5)
    ours_median, reference_median = statistics.median(ours), statistics.median(reference)
    epoch_seconds = summary["train_pairs"] / ours_median
    return {
        "config": str(config),
        **summary,
        "accuracy_at_seconds": clock.accuracy_at,
        "pairs_per_s": ours_median,
        "pairs_per_s_rounds": ours,
        "batch1_pairs_per_s": reference_median,
        "batch1_pairs_per_s_rounds": reference,
        "speedup_vs_batch1": ours_median / reference_median,
        "batch1_whole_batch_gather_pairs_per_s": statistics.median(reference_gather),
        "batch1_whole_batch_gather_pairs_per_s_rounds": reference_gather,
        "speedup_vs_batch1_whole_batch_gather": ours_median / statistics.median(reference_gather),
        **split,
        "data_fraction_of_step": split["data_seconds_per_epoch"] / epoch_seconds,
        "compute_fraction_of_step": split["compute_seconds_per_epoch"] / epoch_seconds,
        "framework_fraction_of_step": 1 - (split["data_seconds_per_epoch"] + split["compute_seconds_per_epoch"])
        / epoch_seconds,
    }


def training_targets(result: dict) -> dict[str, bool | None]:
    """The training targets (CartPole): 0.95 in < 10 s, data < 25% of a step (the batch-size-1 ratio is reported,
    not a target)."""
    seconds = result["seconds_to_val_acc_0.95"]
    return {
        "val_acc_0.95_in_under_10s": None if seconds is None else seconds < 10,
        "data_under_25pct_of_step": result["data_fraction_of_step"] < 0.25,
    }
