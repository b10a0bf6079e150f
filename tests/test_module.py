"""DDTRewardModel takes any RewardNet: a second kind fits without touching the module, hyperparameters stay plain,
checkpoints rebuild the network, and Lightning's own optimization (clipping, accumulation) applies."""

import importlib
import subprocess
import sys

import lightning.pytorch as pl
import pytest
import torch
from lightning.pytorch.callbacks import Callback
from torch import nn
from torch.utils.data import DataLoader

from benchmarks.training import build_from_config
from conftest import CARTPOLE, THIRDS_STATES, thirds_tree
from ddt_lightning.checkpoints import reward_net_from_checkpoint
from ddt_lightning.checks import ConfigError
from ddt_lightning.cli import cli_main
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.reward_nets import RewardNet, build_reward_net, reward_net_config
from ddt_lightning.tree import SoftDecisionTree
from test_preference import StateSum, hand_batch, nll


class LinearReward(RewardNet):
    """``r(x) = scale * (w . x + b)``: a second kind of reward network, with no hard reward."""

    def __init__(self, input_dim: int, scale: float = 1.0) -> None:
        super().__init__(input_dim)
        self.scale = scale
        self.linear = nn.Linear(input_dim, 1)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """``[..., D] -> [...]``."""
        return self.scale * self.linear(states).squeeze(-1)


class ScaledTree(SoftDecisionTree):
    """A subclass of a subclass: its own arguments, then the tree's."""

    def __init__(self, input_dim: int, factor: float = 2.0, depth: int = 1) -> None:
        super().__init__(input_dim, depth=depth)
        self.factor = factor


class Holder(nn.Module):
    """Builds a network in its own ``__init__``: the holder's arguments must not mix into the network's."""

    def __init__(self, input_dim: int, depth: int = 5) -> None:
        super().__init__()
        self.net = SoftDecisionTree(input_dim, depth=2)


def quiet_trainer(tmp_path, **options) -> pl.Trainer:
    defaults = dict(max_epochs=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                    enable_model_summary=False, num_sanity_val_steps=0, accelerator="cpu", default_root_dir=tmp_path)
    return pl.Trainer(**{**defaults, **options})


def test_a_network_records_the_arguments_of_its_own_constructor_call():
    tree = SoftDecisionTree(3, depth=4, reward_range=(0, 2))
    assert tree.init_args == {"input_dim": 3, "depth": 4, "num_classes": 2, "reward_range": (0, 2),
                              "reward_values": None, "beta": 1.0, "learn_beta": False}
    # The concrete class's call is the one recorded, however deep the subclassing.
    assert ScaledTree(2, factor=3.0).init_args == {"input_dim": 2, "factor": 3.0, "depth": 1}
    assert LinearReward(4).init_args == {"input_dim": 4, "scale": 1.0}
    # A module building a network in its __init__ is another object: its depth=5 stays out.
    assert Holder(2).net.init_args["depth"] == 2


def test_the_config_of_a_network_is_plain_and_builds_the_same_network():
    config = reward_net_config(SoftDecisionTree(3, depth=4, reward_range=(0, 2)))
    # Tuples become lists, as YAML writes them.
    assert config == {"class_path": "ddt_lightning.tree.SoftDecisionTree",
                      "init_args": {"input_dim": 3, "depth": 4, "num_classes": 2, "reward_range": [0, 2],
                                    "reward_values": None, "beta": 1.0, "learn_beta": False}}
    rebuilt = build_reward_net(config)
    assert type(rebuilt) is SoftDecisionTree and rebuilt.depth == 4 and rebuilt.class_values.tolist() == [0.0, 2.0]


def test_a_network_built_from_non_plain_values_is_refused():
    class TensorArgument(RewardNet):
        def __init__(self, input_dim: int, offset: torch.Tensor | None = None) -> None:
            super().__init__(input_dim)

    with pytest.raises(ConfigError, match=r"^reward_net must be built from plain values \(numbers, strings, bools, "
                                          r"None, lists, dicts\) so a checkpoint can store them but got "
                                          r"TensorArgument\(offset=<Tensor>\)\.$"):
        DDTRewardModel(TensorArgument(2, offset=torch.zeros(2)))


def test_a_class_that_is_not_a_reward_net_is_refused_as_one():
    with pytest.raises(ConfigError, match=r"^reward_net\.class_path must be a RewardNet subclass but got "
                                          r"'torch\.nn\.Linear' \(a class, not a RewardNet subclass\)\.$"):
        build_reward_net({"class_path": "torch.nn.Linear", "init_args": {"in_features": 2, "out_features": 1}})


def test_a_reward_net_whose_package_is_not_installed_says_so_instead_of_advising_an_import():
    with pytest.raises(ConfigError, match=r"^reward_net\.class_path must be a RewardNet subclass in an imported module "
                                          r"but got 'not_imported_anywhere\.Net' \(no module named "
                                          r"'not_imported_anywhere'\)\.$"):
        build_reward_net({"class_path": "not_imported_anywhere.Net", "init_args": {}})
    assert "not_imported_anywhere" not in sys.modules


def test_a_checkpoints_class_path_imports_only_this_packages_modules(tmp_path, monkeypatch):
    # A module whose name only starts like the package's: a checkpoint naming it must not run its code.
    (tmp_path / "ddt_lightning_extra.py").write_text("raise RuntimeError('imported')\nclass Net:\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ConfigError, match=r"^reward_net\.class_path must be a RewardNet subclass whose module is "
                                          r"imported .* but got 'ddt_lightning_extra\.Net'\.$"):
        build_reward_net({"class_path": "ddt_lightning_extra.Net", "init_args": {}})
    assert "ddt_lightning_extra" not in sys.modules


def test_a_class_missing_from_an_imported_module_is_named_as_a_typo():
    with pytest.raises(ConfigError, match=r"^reward_net\.class_path must be a RewardNet subclass in an imported module "
                                          r"but got 'ddt_lightning\.tree\.SoftDecisionTre' \(module ddt_lightning\.tree "
                                          r"has no SoftDecisionTre\)\.$"):
        build_reward_net({"class_path": "ddt_lightning.tree.SoftDecisionTre", "init_args": {"input_dim": 2}})
    # A package imported without the submodule that would hold the class: an import is missing, not a name.
    importlib.import_module("email")  # the package is imported; "email.not_a_submodule" is not
    with pytest.raises(ConfigError, match=r"^reward_net\.class_path must be a RewardNet subclass whose module is "
                                          r"imported \(import it first, or name it with --import\) but got "
                                          r"'email\.not_a_submodule\.Net'\.$"):
        build_reward_net({"class_path": "email.not_a_submodule.Net", "init_args": {}})


def test_hparams_are_the_networks_config_and_plain_values():
    model = DDTRewardModel(SoftDecisionTree(2, depth=2), lr=0.01)
    assert dict(model.hparams) == {
        "reward_net": {"class_path": "ddt_lightning.tree.SoftDecisionTree",
                       "init_args": {"input_dim": 2, "depth": 2, "num_classes": 2, "reward_range": [0.0, 1.0],
                                     "reward_values": None, "beta": 1.0, "learn_beta": False}},
        "lr": 0.01, "weight_decay": 0.0, "balance_penalty": 0.0,
    }
    assert model.hparams_initial == model.hparams  # what the loggers record


def test_the_cli_records_the_same_hparams_as_python(tmp_path, tiny_cartpole):
    cli = build_from_config(CARTPOLE, tmp_path, tiny_cartpole.cli_args())
    # configs/cartpole.yaml: a depth-2 tree with learned beta, lr 1e-3, weight decay 1e-3.
    python = DDTRewardModel(SoftDecisionTree(2, depth=2, reward_range=[0.0, 1.0], learn_beta=True), lr=0.001,
                            weight_decay=0.001)
    assert dict(cli.model.hparams) == dict(python.hparams)


def test_a_second_kind_of_network_fits_and_evaluates_without_hard_metrics(tmp_path, tiny_cartpole):
    torch.manual_seed(0)
    data = tiny_cartpole.data()
    model = DDTRewardModel(LinearReward(data.input_dim), lr=0.05)
    trainer = quiet_trainer(tmp_path, max_epochs=2)
    trainer.fit(model, datamodule=data)
    metrics = set(trainer.callback_metrics)
    assert {"train/loss", "val/loss", "val/pref_acc"} <= metrics
    assert not any(key.endswith("_hard") for key in metrics)
    predictions = trainer.predict(model, datamodule=data)
    assert set(predictions[0]) == {"soft_reward", "mask"}
    # The linear reward is w . x + b on each real step and 0 on padding.
    batch = next(iter(data.predict_dataloader()))
    expected = model.reward_net.linear(batch["states"].flatten(2)).squeeze(-1) * batch["mask"]
    torch.testing.assert_close(predictions[0]["soft_reward"], expected)


def test_the_balance_penalty_needs_a_tree():
    with pytest.raises(ConfigError, match=r"^balance_penalty must be 0 for a reward_net that is not a "
                                          r"SoftDecisionTree \(LinearReward\) but got 0\.1\.$"):
        DDTRewardModel(LinearReward(2), balance_penalty=0.1)


@pytest.mark.parametrize("make_net", [lambda d: LinearReward(d, scale=3.0), lambda d: SoftDecisionTree(d, depth=3)],
                         ids=["linear", "tree"])
def test_a_checkpoint_rebuilds_the_trained_network(tmp_path, tiny_cartpole, make_net):
    data = tiny_cartpole.data()
    model = DDTRewardModel(make_net(data.input_dim), lr=0.05)
    trainer = quiet_trainer(tmp_path, limit_val_batches=0)
    trainer.fit(model, datamodule=data)
    path = tmp_path / "model.ckpt"
    trainer.save_checkpoint(path)
    checkpoint = torch.load(path, weights_only=True)  # plain values only: no pickled code in it
    assert all(key.startswith("reward_net.") for key in checkpoint["state_dict"])
    rebuilt = reward_net_from_checkpoint(checkpoint, path)
    states = torch.randn(7, data.input_dim)
    assert type(rebuilt) is type(model.reward_net)
    torch.testing.assert_close(rebuilt(states), model.reward_net(states), rtol=0, atol=0)
    # The whole module: Lightning's loader, given the rebuilt network.
    loaded = DDTRewardModel.load_from_checkpoint(path, reward_net=rebuilt, weights_only=True)
    assert dict(loaded.hparams) == dict(model.hparams)


def test_a_first_release_checkpoint_is_refused_with_a_hint_to_refit():
    checkpoint = {"state_dict": {"tree.nodes.weight": torch.ones(3, 2)},
                  "hyper_parameters": {"input_dim": 2, "depth": 2, "lr": 0.001}}
    with pytest.raises(ConfigError, match=r"^ckpt_path must be a checkpoint with a model\.reward_net \(written by "
                                          r"this version of ddt-lightning; refit it\) but got 'old\.ckpt'\.$"):
        reward_net_from_checkpoint(checkpoint, "old.ckpt")


def test_weights_that_do_not_fit_the_network_are_refused():
    checkpoint = {"state_dict": {"reward_net.linear.weight": torch.ones(1, 5), "reward_net.linear.bias": torch.ones(1)},
                  "hyper_parameters": {"reward_net": reward_net_config(LinearReward(2))}}
    with pytest.raises(ConfigError, match=r"^ckpt_path must be a checkpoint whose weights fit its "
                                          r"model\.reward_net but got "
                                          r"'x\.ckpt' \(Error\(s\) in loading state_dict for LinearReward: size "
                                          r"mismatch for linear\.weight"):
        reward_net_from_checkpoint(checkpoint, "x.ckpt")


def test_a_checkpoint_that_lacks_some_weights_is_refused_rather_than_left_half_random():
    checkpoint = {"state_dict": {"reward_net.linear.weight": torch.ones(1, 2)},  # no bias
                  "hyper_parameters": {"reward_net": reward_net_config(LinearReward(2))}}
    with pytest.raises(ConfigError, match=r"^ckpt_path must be a checkpoint whose weights fit its model\.reward_net "
                                          r"but got 'x\.ckpt' \(.*Missing key\(s\) in state_dict: "
                                          r"\"linear\.bias\""):
        reward_net_from_checkpoint(checkpoint, "x.ckpt")


class GradientNorms(Callback):
    """The gradient norm Lightning hands to clipping, and the one the optimizer then steps on."""

    def __init__(self) -> None:
        self.before_clipping: list[float] = []
        self.stepped: list[float] = []

    @staticmethod
    def norm(module: nn.Module) -> float:
        return float(torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in module.parameters()])))

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        self.before_clipping.append(self.norm(pl_module))

    def on_train_start(self, trainer, pl_module) -> None:
        # Lightning runs the closure (forward, backward, clipping) inside optimizer.step(), so the gradients the
        # update used are the ones still there when torch's post-step hook runs.
        trainer.optimizers[0].register_step_post_hook(lambda *_: self.stepped.append(self.norm(pl_module)))


def test_gradient_clip_val_clips_the_gradient_the_optimizer_steps_on(tmp_path, tiny_cartpole):
    torch.manual_seed(0)
    norms = GradientNorms()
    trainer = quiet_trainer(tmp_path, limit_val_batches=0, gradient_clip_val=1e-3, callbacks=[norms])
    # All four features: raw gradients far above the threshold, so torch's 1e-6 guard in the clipping factor
    # stays well inside the tolerance below.
    data = tiny_cartpole.data(num_train_pairs=96, batch_size=16, features=None)
    trainer.fit(DDTRewardModel(SoftDecisionTree(data.input_dim, depth=2), lr=0.05), datamodule=data)
    assert len(norms.stepped) == len(norms.before_clipping) == 6  # 96 pairs in batches of 16
    # Every raw gradient is above the threshold, so each stepped one is clipped to it.
    assert min(norms.before_clipping) > 1e-3
    assert norms.stepped == pytest.approx([1e-3] * 6, rel=1e-4)


def test_accumulate_grad_batches_steps_once_per_two_batches(tmp_path, tiny_cartpole):
    counts = {}
    for accumulate in (1, 2):
        trainer = quiet_trainer(tmp_path, limit_val_batches=0, accumulate_grad_batches=accumulate)
        data = tiny_cartpole.data(num_train_pairs=96, batch_size=16)  # 6 batches
        trainer.fit(DDTRewardModel(SoftDecisionTree(data.input_dim, depth=2)), datamodule=data)
        counts[accumulate] = trainer.global_step
    assert counts == {1: 6, 2: 3}


def one_loader(batches: list[dict]) -> DataLoader:
    """One dataloader that hands out ``batches`` as they are (a list would be read as one loader per batch)."""
    return DataLoader(batches, batch_size=None)


def eval_metrics(tmp_path, net: RewardNet, batches: list[dict]) -> dict[str, float]:
    """The metrics ``Trainer.validate`` logs for ``net`` over hand-made val batches."""
    results = quiet_trainer(tmp_path).validate(DDTRewardModel(net), dataloaders=one_loader(batches), verbose=False)
    return {name: float(value) for name, value in results[0].items()}


def test_the_eval_metrics_are_pair_weighted_over_batches_with_ties_left_out_of_the_accuracy(tmp_path):
    tied = {**hand_batch(), "labels": torch.tensor([1.0, 0.5])}  # returns [[3, 1], [1, 3]]: right, then a tie
    wrong = {"states": torch.tensor([[[[2.0], [0.0]], [[1.0], [0.0]]]]), "mask": torch.ones(1, 2, 2, dtype=torch.bool),
             "labels": torch.tensor([0.0])}  # returns [2, 1], labelled b: wrong
    # Trajectory returns 1, 5, 3 against true returns in the same order.
    trajectories = {"states": torch.tensor([[[1.0], [0.0]], [[2.0], [3.0]], [[3.0], [99.0]]]),
                    "mask": torch.tensor([[True, True], [True, True], [True, False]]),
                    "true_returns": torch.tensor([10.0, 30.0, 20.0])}
    metrics = eval_metrics(tmp_path, StateSum(1), [tied, wrong, trajectories])
    assert metrics["val/loss"] == pytest.approx((nll(2, 1) + nll(-2, 0.5) + nll(1, 0)) / 3, rel=1e-6)
    assert metrics["val/pref_acc"] == 0.5  # 1 right of the 2 decided pairs; the tie counts in neither
    assert metrics["val/return_spearman"] == pytest.approx(1.0)
    assert "val/pref_acc_hard" not in metrics  # StateSum has no hard reward


def test_the_hard_accuracy_reads_the_hard_returns(tmp_path):
    from ddt_lightning.preference import pair_returns

    tree = thirds_tree()
    batch = {"states": torch.tensor([THIRDS_STATES])[..., None], "mask": torch.ones(1, 2, 5, dtype=torch.bool),
             "labels": torch.tensor([1.0])}
    metrics = eval_metrics(tmp_path, tree, [batch])
    assert metrics["val/pref_acc_hard"] == 0.5  # the hard returns tie (10/3 each, test_preference): half right
    with torch.no_grad():
        soft = pair_returns(tree, batch)[0]
    assert soft[0] != soft[1] and metrics["val/pref_acc"] == float(soft[0] > soft[1])


def test_predicted_rewards_are_zero_on_padding_soft_and_hard(tmp_path):
    batch = {"states": torch.tensor([[[1.0], [10.0], [-10.0]]]), "mask": torch.tensor([[True, True, False]])}
    (predicted,) = quiet_trainer(tmp_path).predict(DDTRewardModel(thirds_tree()), dataloaders=one_loader([batch]))
    assert predicted["hard_reward"][0, 2] == 0 and predicted["soft_reward"][0, 2] == 0
    # The real steps keep their rewards: x = 10 reaches leaf 3 (class 3 of 4 over [0, 1]: reward 1).
    assert predicted["hard_reward"][0, 1] == pytest.approx(1.0)


def test_train_loss_is_the_pair_weighted_mean_over_the_epochs_batches(tmp_path):
    net = LinearReward(1)
    with torch.no_grad():
        net.linear.weight.fill_(1.0)
        net.linear.bias.fill_(0.0)  # r(x) = x: the hand batch's returns [[3, 1], [1, 3]]
    single = {"states": torch.tensor([[[[2.0], [0.0]], [[1.0], [0.0]]]]), "mask": torch.ones(1, 2, 2, dtype=torch.bool),
              "labels": torch.tensor([0.0])}  # returns [2, 1]
    # lr this small leaves the weights as set between the two batches (to float precision).
    trainer = quiet_trainer(tmp_path, limit_val_batches=0)
    trainer.fit(DDTRewardModel(net, lr=1e-12, weight_decay=0.0), train_dataloaders=one_loader([hand_batch(), single]))
    expected = (nll(2, 1) + nll(-2, 0) + nll(1, 0)) / 3
    assert float(trainer.callback_metrics["train/loss"]) == pytest.approx(expected, rel=1e-5)


def test_train_loss_starts_afresh_each_epoch(tmp_path):
    import copy

    net = LinearReward(1)
    with torch.no_grad():
        net.linear.weight.fill_(1.0)
        net.linear.bias.fill_(0.0)
    batch = hand_batch()

    def loss_of(reward_net) -> torch.Tensor:
        returns = (reward_net(batch["states"]) * batch["mask"]).sum(-1)  # [pairs, 2]
        return nn.functional.binary_cross_entropy_with_logits(returns[:, 0] - returns[:, 1], batch["labels"])

    # Epoch 2's single batch is scored with the weights after one Adam step from the start.
    stepped = copy.deepcopy(net)
    optimizer = torch.optim.Adam(stepped.parameters(), lr=0.1)
    loss_of(stepped).backward()
    optimizer.step()
    with torch.no_grad():
        first, second = float(loss_of(net)), float(loss_of(stepped))
    assert abs(first - second) > 0.01  # so that a sum carried over from epoch 1 would show
    trainer = quiet_trainer(tmp_path, max_epochs=2, limit_val_batches=0)
    trainer.fit(DDTRewardModel(net, lr=0.1, weight_decay=0.0), train_dataloaders=one_loader([batch]))
    assert float(trainer.callback_metrics["train/loss"]) == pytest.approx(second, rel=1e-5)


def test_the_optimizer_is_adam_with_the_configured_learning_rate_and_weight_decay():
    optimizer = DDTRewardModel(LinearReward(2), lr=0.003, weight_decay=0.01).configure_optimizers()
    assert isinstance(optimizer, torch.optim.Adam)
    assert optimizer.param_groups[0]["lr"] == 0.003 and optimizer.param_groups[0]["weight_decay"] == 0.01


def test_the_training_loss_is_the_bradley_terry_loss_plus_the_balance_penalty():
    torch.manual_seed(0)
    model = DDTRewardModel(SoftDecisionTree(1, depth=1), balance_penalty=0.5)
    batch = hand_batch()  # its one padded step holds 99, which the penalty must leave out
    tree = model.reward_net
    returns = torch.stack([tree(torch.tensor([[1.0], [2.0]])).sum() - tree(torch.tensor([[0.5], [0.5]])).sum(),
                           tree(torch.tensor([[0.0], [1.0]])).sum() - tree(torch.tensor([[3.0]])).sum()])
    real_states = torch.tensor([[1.0], [2.0], [0.5], [0.5], [0.0], [1.0], [3.0]])
    by_hand = (torch.nn.functional.binary_cross_entropy_with_logits(returns, batch["labels"])
               + 0.5 * tree.balance_penalty(real_states))
    assert float(model.training_step(batch, 0).detach()) == pytest.approx(float(by_hand.detach()), rel=1e-6)


@pytest.mark.slow
def test_the_cli_fits_a_reward_net_named_by_class_path(in_tmp_path, tiny_cartpole):
    cli = cli_main(["fit", "--config", CARTPOLE, *tiny_cartpole.cli_args(cache_dir="cache"),
                    "--trainer.logger", "false", "--trainer.callbacks", "[]", "--trainer.gradient_clip_val", "0.5",
                    "--model.reward_net", "test_module.LinearReward", "--model.reward_net.init_args.scale", "2.0"])
    # data.input_dim (2 CartPole features) reached the network through the link.
    assert type(cli.model.reward_net).__name__ == "LinearReward" and cli.model.reward_net.input_dim == 2
    assert cli.model.hparams.reward_net == {"class_path": "test_module.LinearReward",
                                            "init_args": {"input_dim": 2, "scale": 2.0}}
    assert "test/pref_acc" in cli.trainer.callback_metrics and "test/pref_acc_hard" not in cli.trainer.callback_metrics


@pytest.mark.slow
def test_a_tree_too_deep_for_memory_fails_in_one_line_through_the_cli(in_tmp_path, tiny_cartpole):
    result = subprocess.run(
        [sys.executable, "-m", "ddt_lightning", "fit", "--config", CARTPOLE, *tiny_cartpole.cli_args(cache_dir="cache"),
         "--trainer.logger", "false", "--model.reward_net.init_args.depth", "30"],
        capture_output=True, text=True, timeout=300, cwd=in_tmp_path,
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    # The constructor's check, or, on a machine with more than the parameters' 44 GiB free, the training check.
    assert last.startswith(("error: depth must be small enough to fit in memory (a depth-30 tree over input size 2 "
                            "needs 44.0 GiB for its parameters; ",
                            "error: reward_net must be small enough to fit in memory (training it needs ")), last
    assert "available" in last and ("depth=30" in last or "depth-30" in last)
