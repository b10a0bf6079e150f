"""The speed-ups keep behaviour: thread setting is scoped, and train/loss is still the epoch's pair-weighted mean."""

from __future__ import annotations

import lightning.pytorch as pl
import pytest
import torch
from lightning.pytorch.callbacks import Callback

from ddt_lightning.data import GymPreferenceDataModule
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.threads import TorchThreads


def test_torch_threads_sets_and_restores_the_thread_count() -> None:
    before = torch.get_num_threads()
    callback = TorchThreads(num_threads=1)
    callback.setup(None, None, "fit")
    assert torch.get_num_threads() == 1
    callback.teardown(None, None, "fit")
    assert torch.get_num_threads() == before


def test_torch_threads_rejects_a_count_below_one() -> None:
    with pytest.raises(ValueError, match=r"^num_threads must be an integer >= 1 but got 0\.$"):
        TorchThreads(num_threads=0)


class RecordLosses(Callback):
    """Keeps each training batch's loss and size, to recompute the epoch mean independently."""

    def __init__(self) -> None:
        self.losses: list[tuple[float, int]] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.losses.append((float(outputs["loss"]), batch["labels"].shape[0]))


def test_train_loss_is_the_pair_weighted_mean_of_the_epochs_batch_losses(tmp_path) -> None:
    data = GymPreferenceDataModule(
        num_trajectories=30, horizon=20, snippet_length=5, num_train_pairs=50, num_val_pairs=10, num_test_pairs=10,
        ties="half",
        cache_dir=None, batch_size=16,  # 50 pairs: batches of 16, 16, 16 and 2, so the weighting matters
    )
    model = DDTRewardModel(input_dim=data.input_dim, depth=2, lr=0.05)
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
    fused = DDTRewardModel(input_dim=3, depth=3, lr=1e-2, weight_decay=1e-3)
    plain = DDTRewardModel(input_dim=3, depth=3, lr=1e-2, weight_decay=1e-3)
    plain.load_state_dict(fused.state_dict())
    optimizers = fused.configure_optimizers(), torch.optim.Adam(plain.parameters(), lr=1e-2, weight_decay=1e-3)
    x = torch.randn(64, 3)
    for _ in range(20):
        for model, optimizer in zip((fused, plain), optimizers):
            optimizer.zero_grad()
            (model.tree(x) ** 2).sum().backward()
            optimizer.step()
    for a, b in zip(fused.parameters(), plain.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    assert not torch.equal(fused.tree.nodes.weight, DDTRewardModel(input_dim=3, depth=3).tree.nodes.weight)
