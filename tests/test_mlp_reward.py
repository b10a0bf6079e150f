"""The MLP reward: a forward pass worked by hand, its checks and estimate, and a fit through the CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from mlflow import MlflowClient

import ddt_lightning
from conftest import REPO, tiny_cli_args
from ddt_lightning.checks import ConfigError
from ddt_lightning.mlp_reward import MLPReward
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.reward_nets import build_reward_net, reward_net_config

CARTPOLE_MLP = str(REPO / "configs" / "cartpole_mlp.yaml")


def test_forward_matches_a_hand_worked_pass():
    net = MLPReward(2, hidden_sizes=[2], activation="relu")
    with torch.no_grad():
        net.layers[0].weight.copy_(torch.tensor([[1.0, 0.0], [1.0, 1.0]]))
        net.layers[0].bias.copy_(torch.tensor([0.0, 0.5]))
        net.layers[2].weight.copy_(torch.tensor([[2.0, 3.0]]))
        net.layers[2].bias.copy_(torch.tensor([0.25]))
    states = torch.tensor([[[1.0, -2.0], [0.5, 1.0]]])  # [1, 2, D]: leading dims are kept
    # (1, -2): hidden relu(1, -0.5) = (1, 0), reward 2*1 + 3*0 + 0.25 = 2.25.
    # (0.5, 1): hidden relu(0.5, 2) = (0.5, 2), reward 2*0.5 + 3*2 + 0.25 = 7.25.
    torch.testing.assert_close(net(states), torch.tensor([[2.25, 7.25]]))


def test_tanh_layers_and_a_linear_reward():
    tanh = MLPReward(1, hidden_sizes=[1], activation="tanh")
    linear = MLPReward(2, hidden_sizes=[])
    with torch.no_grad():
        for layer in (tanh.layers[0], tanh.layers[2]):
            layer.weight.fill_(1.0)
            layer.bias.zero_()
        linear.layers[0].weight.copy_(torch.tensor([[3.0, -1.0]]))
        linear.layers[0].bias.fill_(1.0)
    torch.testing.assert_close(tanh(torch.tensor([[0.5]])), torch.tensor([np.tanh(0.5)], dtype=torch.float32))
    torch.testing.assert_close(linear(torch.tensor([[1.0, 2.0]])), torch.tensor([2.0]))


def test_it_is_a_soft_only_reward_net_that_a_checkpoint_can_rebuild():
    net = MLPReward(3, hidden_sizes=(8, 4), activation="tanh")
    assert ddt_lightning.MLPReward is MLPReward and not net.has_hard_reward
    config = reward_net_config(net)
    assert config == {"class_path": "ddt_lightning.mlp_reward.MLPReward",
                      "init_args": {"input_dim": 3, "hidden_sizes": [8, 4], "activation": "tanh"}}
    rebuilt = build_reward_net(config)
    rebuilt.load_state_dict(net.state_dict())
    states = torch.randn(5, 3)
    torch.testing.assert_close(rebuilt(states), net(states))
    assert DDTRewardModel(net).hparams["reward_net"] == config


@pytest.mark.parametrize(("settings", "message"), [
    ({"hidden_sizes": [4, 0]}, r"hidden_sizes must be a list of integers >= 1 but got \[4, 0\]\."),
    ({"hidden_sizes": [True]}, r"hidden_sizes must be a list of integers >= 1 but got \[True\]\."),
    ({"input_dim": 0}, r"input_dim must be an integer >= 1 but got 0\."),
    ({"activation": "sigmoid"},
     r"activation must be one of \{'relu', 'tanh', 'elu', 'gelu', 'silu'\} but got 'sigmoid'\."),
])
def test_bad_settings_fail_in_one_line(settings, message):
    with pytest.raises(ConfigError, match=rf"^{message}$"):
        MLPReward(**{"input_dim": 2, **settings})


@pytest.mark.parametrize("features", [1, 3])
def test_states_of_another_width_fail_in_one_line(features):
    with pytest.raises(ConfigError, match=rf"^states\.shape\[-1\] must be input_dim=2 but got \(5, {features}\)\.$"):
        MLPReward(2)(torch.zeros(5, features))


def test_the_activation_estimate_covers_the_tensors_of_a_pass():
    net = MLPReward(4, hidden_sizes=[32, 16])
    states = 1000
    # Training keeps each hidden layer's output and activation, (32 + 16) * 2 floats a state, and the output.
    assert net.activation_bytes(states, training=True) >= 4 * states * (2 * (32 + 16) + 1)
    # Without gradients, two consecutive layers at most: the widest and its activation.
    assert 4 * states * 2 * 32 <= net.activation_bytes(states, training=False) < net.activation_bytes(states, True)
    assert net.activation_bytes(2 * states, training=True) == 2 * net.activation_bytes(states, training=True)


@pytest.mark.slow
def test_a_tiny_fit_through_the_cli_logs_soft_metrics_and_loads_by_run_id(in_tmp_path, caplog):
    from ddt_lightning.cli import cli_main
    from ddt_lightning.reward import load_reward

    uri = f"sqlite:///{in_tmp_path}/mlruns/mlflow.db"
    cli = cli_main(["fit", "--config", CARTPOLE_MLP, *tiny_cli_args(cache_dir=in_tmp_path / "cache"),
                    "--trainer.logger.init_args.tracking_uri", uri, "--trainer.log_every_n_steps", "1"])
    run_id = cli.trainer.logger.run_id
    # The tree-only diagnostics say on the console that they are skipped, as explain says it.
    assert ("Tree figures, rules and tree.json need a SoftDecisionTree; MLPReward is not one, so they are skipped."
            in caplog.messages)
    run = MlflowClient(uri).get_run(run_id)
    assert run.info.status == "FINISHED"
    assert MlflowClient(uri).get_experiment(run.info.experiment_id).name == "cartpole_mlp"
    assert run.data.params["reward_net/class_path"] == "ddt_lightning.mlp_reward.MLPReward"
    assert 0.0 <= run.data.metrics["test/pref_acc"] <= 1.0
    assert "test/pref_acc_hard" not in run.data.metrics  # the MLP has no hard reward
    # By run id, the run's best checkpoint: the weights the test after fit loaded into the module.
    reward = load_reward(run_id, uri)
    assert isinstance(reward.net, MLPReward) and reward.run_id == run_id and reward.env_id == "CartPole-v1"
    assert Path(reward.source) == Path(cli.trainer.checkpoint_callback.best_model_path)
    states = torch.randn(6, 4)
    with torch.no_grad():
        expected = cli.model.reward_net.cpu()(states[:, [0, 2]])
    torch.testing.assert_close(reward(states), expected)
    last = load_reward(run_id, uri, which="last")
    assert Path(last.source).name == "last.ckpt" and last.run_id == run_id
    torch.testing.assert_close(last(states), load_reward(last.source)(states))
