"""The speed-ups keep behaviour: thread setting is scoped, train/loss is the epoch's pair-weighted mean, fused Adam
follows plain Adam, and the per-step shortcuts (profiler, batch transfer) match what they replace."""

from __future__ import annotations

from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch
import yaml
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.profilers import SimpleProfiler
from lightning.pytorch.utilities import move_data_to_device

from benchmarks.training import build_from_config
from ddt_lightning.data.batches import move_batch
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.profiler import NullProfiler
from ddt_lightning.threads import TorchThreads
from ddt_lightning.tree import SoftDecisionTree

REPO = Path(__file__).resolve().parents[1]


def test_torch_threads_sets_and_restores_the_thread_count() -> None:
    original = torch.get_num_threads()
    try:
        torch.set_num_threads(3)  # a count the callback neither sets nor could restore by chance
        for count in (1, 2):
            callback = TorchThreads(num_threads=count)
            callback.setup(None, None, "fit")
            assert torch.get_num_threads() == count
            callback.teardown(None, None, "fit")
            assert torch.get_num_threads() == 3
    finally:
        torch.set_num_threads(original)


def test_torch_threads_rejects_a_count_below_one() -> None:
    with pytest.raises(ValueError, match=r"^num_threads must be an integer >= 1 but got 0\.$"):
        TorchThreads(num_threads=0)


class RecordLosses(Callback):
    """Keeps each training batch's loss and size, to recompute the epoch mean independently."""

    def __init__(self) -> None:
        self.losses: list[tuple[float, int]] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.losses.append((float(outputs["loss"]), batch["labels"].shape[0]))


def test_train_loss_is_the_pair_weighted_mean_of_the_epochs_batch_losses(tmp_path, tiny_cartpole) -> None:
    data = tiny_cartpole.data(num_train_pairs=50, batch_size=16)  # batches of 16, 16, 16 and 2: the weighting matters
    model = DDTRewardModel(SoftDecisionTree(data.input_dim, depth=2), lr=0.05)
    record = RecordLosses()
    trainer = pl.Trainer(
        max_epochs=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        limit_val_batches=0, num_sanity_val_steps=0, callbacks=[record], default_root_dir=tmp_path,
    )
    trainer.fit(model, datamodule=data)
    assert [size for _, size in record.losses] == [16, 16, 16, 2]
    expected = sum(loss * size for loss, size in record.losses) / 50
    assert float(trainer.callback_metrics["train/loss"]) == pytest.approx(expected, rel=1e-6)


def test_fused_adam_follows_the_plain_adam_trajectory() -> None:
    torch.manual_seed(0)
    fused = DDTRewardModel(SoftDecisionTree(3, depth=3), lr=1e-2, weight_decay=1e-3)
    plain = DDTRewardModel(SoftDecisionTree(3, depth=3), lr=1e-2, weight_decay=1e-3)
    plain.load_state_dict(fused.state_dict())
    initial = fused.reward_net.nodes.weight.detach().clone()
    optimizers = fused.configure_optimizers(), torch.optim.Adam(plain.parameters(), lr=1e-2, weight_decay=1e-3)
    assert optimizers[0].defaults["fused"] is True and not optimizers[1].defaults["fused"]
    x = torch.randn(64, 3)
    for _ in range(20):
        for model, optimizer in zip((fused, plain), optimizers):
            optimizer.zero_grad()
            (model.reward_net(x) ** 2).sum().backward()
            optimizer.step()
    for a, b in zip(fused.parameters(), plain.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(fused.reward_net.nodes.weight, initial, atol=1e-3)  # the steps did move the weights



@pytest.mark.parametrize("device", ["cpu", "meta"])
def test_move_batch_matches_lightnings_generic_transfer(device: str) -> None:
    batch = {
        "states": torch.randn(4, 2, 5, 2), "mask": torch.rand(4, 2, 5) > 0.3, "labels": torch.rand(4),
    }
    moved, expected = move_batch(batch, torch.device(device)), move_data_to_device(batch, torch.device(device))
    assert moved.keys() == expected.keys()
    for key in batch:
        assert (moved[key].device, moved[key].dtype, moved[key].shape) == (
            expected[key].device, expected[key].dtype, expected[key].shape)
    if device == "cpu":  # no copy to the same device, as in Lightning's
        assert all(moved[key] is batch[key] for key in batch)


def test_datamodule_moves_its_batches_itself(tiny_cartpole, monkeypatch) -> None:
    import ddt_lightning.data.base as base

    calls = []
    monkeypatch.setattr(base, "move_batch", lambda batch, device: calls.append(device) or move_batch(batch, device))
    data = tiny_cartpole.data()
    data.setup("fit")
    batch = next(iter(data.train_dataloader()))
    moved = data.transfer_batch_to_device(batch, torch.device("meta"), 0)
    assert {key: value.device.type for key, value in moved.items()} == {key: "meta" for key in batch}
    assert calls == [torch.device("meta")]  # by move_batch, not Lightning's generic walk


def test_null_profiler_hands_out_one_reusable_no_op_context() -> None:
    profiler = NullProfiler()
    outer, inner = profiler.profile("[Callback]a.on_train_batch_end"), profiler.profile("[LightningModule].b")
    assert outer is inner
    with outer:
        with inner:  # Lightning nests hook calls
            pass
    assert profiler.summary() == ""


def test_configs_use_the_null_profiler_and_the_command_line_can_replace_it(tmp_path) -> None:
    for name in ("mnist", "mnist_digits"):  # their data needs the MNIST files, so read these two as YAML
        trainer = yaml.safe_load((REPO / "configs" / f"{name}.yaml").read_text())["trainer"]
        assert trainer["profiler"] == {"class_path": "ddt_lightning.profiler.NullProfiler"}, name
    cli = build_from_config(REPO / "configs" / "cartpole.yaml", tmp_path)
    assert type(cli.trainer.profiler) is NullProfiler
    cli = build_from_config(REPO / "configs" / "cartpole.yaml", tmp_path, ["--trainer.profiler=simple"])
    assert isinstance(cli.trainer.profiler, SimpleProfiler)
