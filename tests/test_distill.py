"""``ddt-lightning distill``: the fidelity metrics and the two objectives against hand-worked values, a tree teacher
distilled into a tree of its own shape end to end on a tiny CartPole, and the one-line answer to each bad input."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import mlflow.artifacts
import pytest
import torch
import yaml
from mlflow.tracking import MlflowClient

from conftest import REPO, tiny_data_settings
from ddt_lightning import entry
from ddt_lightning.checkpoints import write_reward_checkpoint
from ddt_lightning.checks import ConfigError
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.diagnostics.held_out import HeldOutData, held_out_data
from ddt_lightning.distill.command import DEFAULT_EXPERIMENT, main
from ddt_lightning.distill.config import FitSettings, load_distill_config
from ddt_lightning.distill.fidelity import fidelity, held_out_pref_acc
from ddt_lightning.distill.objectives import (
    RewardRegression, TeacherPreferences, TrainingData, batches, fit_student,
)
from ddt_lightning.policy.runs import experiment_name
from ddt_lightning.reward import load_reward
from ddt_lightning.reward_nets import RewardNet
from ddt_lightning.tree import SoftDecisionTree
from test_preference import nll  # the Bradley-Terry loss of one pair, written out

DISTILL_CARTPOLE = REPO / "configs" / "distill_cartpole.yaml"
DISTILL_MNIST = REPO / "configs" / "distill_mnist_digits.yaml"
UPRIGHT = {"class_path": "ddt_lightning.data.CartPoleUprightReward",
           "init_args": {"x_limit": 2.4, "angle_limit_deg": 12.0}}


class PowerReward(RewardNet):
    """``r(x) = x_0 ** power``: a reward whose numbers can be worked by hand."""

    def __init__(self, input_dim: int = 1, power: int = 1, offset: float = 0.0, scale: float = 1.0) -> None:
        super().__init__(input_dim)
        self.power, self.offset, self.scale = power, offset, scale

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        """``[..., D] -> [...]``."""
        return self.offset + self.scale * states[..., 0] ** self.power


def hand_held_out() -> HeldOutData:
    """Three held-out trajectories of two 1-D steps, (0, 5), (1, 3) and (2, 4), each step its own state."""
    obs = torch.tensor([[[0.0], [5.0]], [[1.0], [3.0]], [[2.0], [4.0]]])
    trajectories = TrajectorySet.from_padded(obs, true_rewards=torch.zeros(3, 2))
    # Pairs of whole trajectories: 1 over 2, 3 over 2, 3 over 1, and a tie (left out of accuracy).
    pairs = PreferencePairs(trajectory=torch.tensor([[0, 1], [1, 2], [0, 2], [0, 0]]), start=torch.zeros(4, 2).long(),
                            length=torch.full((4, 2), 2), labels=torch.tensor([1.0, 0.0, 0.0, 0.5]))
    every = torch.arange(6)
    return HeldOutData(trajectories, every, every, torch.arange(3), pairs, torch.tensor([[0, 1], [2, 3], [4, 5]]),
                       None, ("x",))


# --- fidelity -----------------------------------------------------------------------------------------------------

def test_fidelity_of_a_squared_student_to_a_linear_teacher_matches_the_hand_worked_values():
    close = fidelity(PowerReward(power=2), PowerReward(power=1), hand_held_out())
    # States 0..5 against their squares: cov = sum x^3 - 6 * 2.5 * 55/6 = 87.5, var x = 17.5,
    # var x^2 = sum x^4 - 6 (55/6)^2 = 979 - 3025/6.
    assert close.pearson == pytest.approx(87.5 / math.sqrt(17.5 * (979 - 3025 / 6)))
    # Fidelity is the held-out states': training states of their own (two of them, a Pearson of 1) change nothing.
    other_train = dataclasses.replace(hand_held_out(), train_states=torch.tensor([0, 1]))
    assert fidelity(PowerReward(power=2), PowerReward(power=1), other_train).pearson == pytest.approx(close.pearson)
    # Returns: teacher (5, 4, 6), student (25, 10, 20); ranks (2, 1, 3) and (3, 1, 2): 1 - 6 * 2 / (3 * 8).
    assert close.spearman == pytest.approx(0.5)
    # EPIC of state rewards compares r(s') over the transitions: next states 5, 3, 4 give (5, 3, 4) and
    # (25, 9, 16), rho = 16 / sqrt(2 * 1158 / 9), distance sqrt((1 - rho) / 2).
    rho = 16 / math.sqrt(2 * 1158 / 9)
    assert close.epic_distance == pytest.approx(math.sqrt((1 - rho) / 2))
    assert close.metrics() == {"distill/pearson": close.pearson, "distill/spearman": close.spearman,
                               "distill/epic_distance": close.epic_distance}


def test_a_positive_affine_copy_has_fidelity_one_and_a_negated_one_epic_one():
    data, teacher = hand_held_out(), PowerReward(power=1)
    copy = fidelity(PowerReward(power=1, offset=3.0, scale=0.5), teacher, data)
    assert (copy.pearson, copy.spearman, copy.epic_distance) == pytest.approx((1.0, 1.0, 0.0), abs=1e-7)
    negated = fidelity(PowerReward(power=1, scale=-1.0), teacher, data)
    assert (negated.pearson, negated.spearman, negated.epic_distance) == pytest.approx((-1.0, -1.0, 1.0))


def test_held_out_pref_acc_counts_the_decided_pairs_a_reward_orders_as_labelled():
    data = hand_held_out()
    # Teacher returns 5, 4, 6 order all three decided pairs right; the student's 25, 10, 20 put 1 over 3.
    assert held_out_pref_acc(PowerReward(power=1), data) == pytest.approx(1.0)
    assert held_out_pref_acc(PowerReward(power=2), data) == pytest.approx(2 / 3)


# --- objectives -------------------------------------------------------------------------------------------------

def line_data() -> TrainingData:
    """States 0..3 (1-D), the training states, and 10 and -7 of another split; one pair: steps (0, 1) against (2, 3).

    The other split's states are far off, so a target or a span taken over every state, not the training ones, shows.
    """
    return TrainingData(torch.tensor([0.0, 1.0, 2.0, 3.0, 10.0, -7.0])[:, None], torch.arange(4),
                        torch.tensor([[[0, 1], [2, 3]]]), torch.ones(1, 2, 2, dtype=torch.bool))


def test_regression_loss_is_zero_for_an_affine_copy_and_two_times_one_minus_rho_otherwise():
    objective = RewardRegression()
    assert objective.prepare(PowerReward(power=1), SoftDecisionTree(1), line_data()) == 4
    # Standardising both sides removes the scale and offset a tree cannot copy.
    assert float(objective.loss(PowerReward(power=1, offset=7.0, scale=3.0), None)) == pytest.approx(0.0, abs=1e-6)
    # x against x^2 over 0..3: cov = 36 - 4 * 1.5 * 3.5 = 15, var x = 5, var x^2 = 98 - 4 * 3.5^2 = 49.
    rho = 15 / math.sqrt(5 * 49)
    assert float(objective.loss(PowerReward(power=2), None)) == pytest.approx(2 * (1 - rho), rel=1e-5)
    # A batch standardises the student over its own states: states 0 and 3 against their targets +-1.5/sqrt(1.25).
    batch = objective.loss(PowerReward(power=2), torch.tensor([0, 3]))
    assert float(batch) == pytest.approx(((1 - 1.5 / math.sqrt(1.25)) ** 2 + (1 - 1.5 / math.sqrt(1.25)) ** 2) / 2,
                                         rel=1e-5)


@pytest.mark.parametrize(("settings", "label"), [
    # Teacher returns 0 + 1 and 2 + 3: difference -4. Auto: teacher span 3 over the student's span 2.
    ({}, 1 / (1 + math.exp(4 / 1.5))),
    ({"temperature": 2.0}, 1 / (1 + math.exp(2.0))),
    ({"hard": True}, 0.0),
])
def test_teacher_preferences_label_each_pair_by_the_teachers_returns(settings, label):
    objective = TeacherPreferences(**settings)
    assert objective.prepare(PowerReward(power=1), SoftDecisionTree(1, reward_range=(0.0, 2.0)), line_data()) == 1
    assert objective.labels.tolist() == pytest.approx([label])
    # The teacher itself as the student: returns differ by -4, so the loss is the cross-entropy of sigmoid(-4).
    expected = nll(-4.0, label)
    assert float(objective.loss(PowerReward(power=1), None)) == pytest.approx(expected, rel=1e-5)
    assert float(objective.loss(PowerReward(power=1), torch.tensor([0]))) == pytest.approx(expected, rel=1e-5)


def two_pair_data() -> TrainingData:
    """States 1..4 (1-D), the training states, and 10 and -7 of another split; two pairs: steps (0, 1) against
    (2, 3), returns 3 and 7 by the identity, and (0, 3) against (1, 2), a tie at 5 and 5."""
    return TrainingData(torch.tensor([1.0, 2.0, 3.0, 4.0, 10.0, -7.0])[:, None], torch.arange(4),
                        torch.tensor([[[0, 1], [2, 3]], [[0, 3], [1, 2]]]), torch.ones(2, 2, 2, dtype=torch.bool))


@pytest.mark.parametrize(("settings", "labels"), [
    # Auto: the teacher's span over the training states, 4 - 1, over the student's 2 - 0.
    ({}, [1 / (1 + math.exp(4 / 1.5)), 0.5]),
    ({"hard": True}, [0.0, 0.5]),  # an exact tie is half, not a loss for either side
])
def test_teacher_preferences_over_two_pairs_a_tie_is_half_and_a_batch_reads_its_own_labels(settings, labels):
    objective = TeacherPreferences(**settings)
    assert objective.prepare(PowerReward(power=1), SoftDecisionTree(1, reward_range=(0.0, 2.0)), two_pair_data()) == 2
    assert objective.labels.tolist() == pytest.approx(labels)
    assert objective.used_temperature == (None if settings else pytest.approx(1.5))

    # The teacher itself as the student: return differences -4 and 0.
    first, second = nll(-4.0, labels[0]), nll(0.0, labels[1])
    assert float(objective.loss(PowerReward(power=1), None)) == pytest.approx((first + second) / 2, rel=1e-5)
    assert float(objective.loss(PowerReward(power=1), torch.tensor([1]))) == pytest.approx(math.log(2), rel=1e-5)
    assert float(objective.loss(PowerReward(power=1), torch.tensor([0]))) == pytest.approx(first, rel=1e-5)


def test_fit_student_takes_the_configured_adam_steps_on_the_configured_threads_then_restores_them():
    torch.manual_seed(0)
    student = SoftDecisionTree(1, depth=1)
    by_hand = SoftDecisionTree(1, depth=1)
    by_hand.load_state_dict(student.state_dict())
    objective = RewardRegression()
    objective.prepare(PowerReward(power=2), student, line_data())
    settings = FitSettings(steps=3, lr=0.05, weight_decay=0.5, batch_size=None, threads=1)
    # torch's own Adam, three full-batch steps with the same lr and weight decay.
    optimizer = torch.optim.Adam(by_hand.parameters(), lr=0.05, weight_decay=0.5)
    for _ in range(3):
        optimizer.zero_grad()
        objective.loss(by_hand, None).backward()
        optimizer.step()
    threads_seen = []
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        fit = fit_student(student, objective, 4, settings, torch.Generator().manual_seed(0),
                          lambda: threads_seen.append(torch.get_num_threads()))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(previous)
    assert threads_seen == [1, 1, 1]
    for name, value in student.state_dict().items():
        assert torch.allclose(value, by_hand.state_dict()[name], atol=1e-6), name
    with torch.no_grad():
        assert fit["loss"] == pytest.approx(float(objective.loss(by_hand, None)), rel=1e-5)


def test_the_experiment_is_the_teacher_runs_own_with_distill_after_it(in_tmp_path):
    client = MlflowClient(f"sqlite:///{in_tmp_path}/mlflow.db")
    teacher_run = client.create_run(client.create_experiment("cartpole_mlp")).info.run_id
    assert experiment_name(None, client, teacher_run, DEFAULT_EXPERIMENT) == "cartpole_mlp-distill"
    assert experiment_name(None, client, None, DEFAULT_EXPERIMENT) == "distill"  # a teacher checkpoint of no run
    assert experiment_name("mine", client, teacher_run, DEFAULT_EXPERIMENT) == "mine"


def test_the_seed_flag_wins_over_the_config_and_weight_decay_and_threads_are_checked(in_tmp_path):
    path = in_tmp_path / "distill.yaml"
    path.write_text(yaml.safe_dump({**yaml.safe_load(DISTILL_CARTPOLE.read_text()), "seed": 5}))
    assert load_distill_config(path).seed == 5
    assert load_distill_config(path, seed=3).seed == 3
    for fit, message in (({"weight_decay": -0.1}, "fit.weight_decay must be a number >= 0 but got -0.1."),
                         ({"threads": 0}, "fit.threads must be an integer >= 1 but got 0.")):
        path.write_text(yaml.safe_dump({**yaml.safe_load(DISTILL_CARTPOLE.read_text()), "fit": fit}))
        with pytest.raises(ConfigError) as error:
            load_distill_config(path)
        assert str(error.value) == message


def test_batches_are_every_item_for_a_full_batch_and_each_item_once_per_pass_otherwise():
    generator = torch.Generator().manual_seed(0)
    assert next(batches(5, None, generator)) is None
    assert next(batches(5, 5, generator)) is None
    drawn = batches(5, 2, generator)
    first_pass = [next(drawn) for _ in range(3)]
    assert [batch.numel() for batch in first_pass] == [2, 2, 1]
    assert sorted(torch.cat(first_pass).tolist()) == [0, 1, 2, 3, 4]
    # Regression standardises the student's rewards over a batch, so a last batch of one would teach nothing.
    drawn = batches(5, 2, generator, min_size=2)
    first_pass = [next(drawn) for _ in range(2)]
    assert [batch.numel() for batch in first_pass] == [2, 3]
    assert sorted(torch.cat(first_pass).tolist()) == [0, 1, 2, 3, 4]
    assert next(drawn).numel() == 2  # the next pass


# --- end to end ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tree_teacher(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A depth-2 tree teacher on the tiny CartPole data, written directly: low reward once the pole leans past
    about 0.1 rad either way, high while it is near upright."""
    teacher = SoftDecisionTree(2, depth=2, learn_beta=True)
    with torch.no_grad():
        teacher.nodes.weight.copy_(torch.tensor([[0.0, 20.0], [5.0, 0.0], [0.0, -20.0]]))
        teacher.nodes.bias.copy_(torch.tensor([-2.0, 0.0, -2.0]))
        teacher.leaf_logits.copy_(torch.tensor([[2.0, -2.0], [3.0, -3.0], [2.5, -2.5], [-3.0, 3.0]]))
    data = {"class_path": "ddt_lightning.data.GymPreferenceDataModule",
            "init_args": {**tiny_data_settings(), "cache_dir": None, "true_reward": UPRIGHT}}
    path = tmp_path_factory.mktemp("teacher") / "teacher.ckpt"
    write_reward_checkpoint(path, teacher, data, 0.01, 0.0)
    return path


def tiny_config(folder: Path, **changes: object) -> Path:
    """configs/distill_cartpole.yaml on the teacher's own (tiny) data, 2,000 steps, with ``changes`` applied."""
    config = yaml.safe_load(DISTILL_CARTPOLE.read_text())
    config["data"] = None
    config["fit"]["steps"] = 2000
    config.update(changes)
    path = folder / "distill.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


@pytest.mark.parametrize("objective", ["regression", "preferences"])
def test_a_tree_teacher_is_distilled_into_its_own_shape_with_fidelity_at_least_099(objective, tree_teacher,
                                                                                    in_tmp_path, capsys):
    uri = f"sqlite:///{in_tmp_path}/mlruns/mlflow.db"
    assert main(["--teacher-ckpt", str(tree_teacher), "--config", str(tiny_config(in_tmp_path)),
                 "--objective", objective, "--tracking-uri", uri]) == 0
    client = MlflowClient(uri)
    (run,) = client.search_runs([client.get_experiment_by_name("distill").experiment_id])
    metrics = run.data.metrics
    # The student follows the teacher on the held-out states.
    assert metrics["distill/pearson"] >= 0.99
    assert run.info.status == "FINISHED"
    assert run.data.params["objective"] == {"regression": "RewardRegression",
                                            "preferences": "TeacherPreferences"}[objective]
    # The student's checkpoint is a fit's: load_reward reads it, and it is the student the metrics describe.
    (checkpoint,) = (in_tmp_path / "mlruns" / "distill" / run.info.run_id / "checkpoints").glob("best-*.ckpt")
    student, teacher = load_reward(checkpoint), load_reward(tree_teacher)
    data = held_out_data(student.data_module())
    assert isinstance(student.net, SoftDecisionTree) and student.data_config == teacher.data_config
    assert fidelity(student.net, teacher.net, data).pearson == pytest.approx(metrics["distill/pearson"])
    assert held_out_pref_acc(student.net, data) == pytest.approx(metrics["test/pref_acc"])
    assert held_out_pref_acc(teacher.net, data) == pytest.approx(metrics["test/teacher_pref_acc"])
    assert metrics["test/pref_acc_gap"] == pytest.approx(metrics["test/teacher_pref_acc"] - metrics["test/pref_acc"])
    # A fit's figures and report, the checkpoint (where load_reward looks by run id) and the results.
    artifacts = {item.path for item in client.list_artifacts(run.info.run_id)}
    assert {"figures", "alignment", "tree.txt", "best-distilled", "distill"} <= artifacts
    results = mlflow.artifacts.load_dict(f"{run.info.artifact_uri}/distill/results.json")
    assert results["metrics"]["distill/pearson"] == pytest.approx(metrics["distill/pearson"])
    assert results["diagnostics"]["test/effective_nodes"] == metrics["test/effective_nodes"]
    assert load_reward(run.info.run_id, tracking_uri=uri).net.state_dict().keys() == student.net.state_dict().keys()
    out = capsys.readouterr().out
    assert f"  {'trajectory returns, Spearman':<42}{'':>9}{metrics['distill/spearman']:>9.3f}" in out.splitlines()


def test_the_seed_sets_the_students_initial_weights_and_the_gap_is_the_teachers_lead(tree_teacher, in_tmp_path):
    uri = f"sqlite:///{in_tmp_path}/mlruns/mlflow.db"
    config = tiny_config(in_tmp_path)
    students = {}
    for seed in (0, 7):
        assert main(["--teacher-ckpt", str(tree_teacher), "--config", str(config), "--seed", str(seed),
                     "--steps", "1", "--tracking-uri", uri, "--experiment", f"seed{seed}"]) == 0
        (checkpoint,) = (in_tmp_path / "mlruns" / f"seed{seed}").glob("*/checkpoints/best-*.ckpt")
        students[seed] = load_reward(checkpoint).net.nodes.weight.detach()
        client = MlflowClient(uri)
        (run,) = client.search_runs([client.get_experiment_by_name(f"seed{seed}").experiment_id])
        metrics = run.data.metrics
        gap = metrics["test/teacher_pref_acc"] - metrics["test/pref_acc"]
        assert gap > 0.05  # one step leaves the student far from the teacher, so the gap's sign shows
        assert metrics["test/pref_acc_gap"] == pytest.approx(gap)
    student_settings = yaml.safe_load(config.read_text())["student"]
    for seed, weights in students.items():
        torch.manual_seed(seed)
        initial = SoftDecisionTree(2, **student_settings).nodes.weight.detach()
        # One Adam step moves each weight by about the learning rate (0.01) at most.
        assert (weights - initial).abs().max() <= 0.0101, seed
    assert (students[0] - students[7]).abs().max() > 0.05


@pytest.mark.parametrize(("flags", "changes", "message"), [
    (["--teacher-ckpt", "missing.ckpt"], {},
     "--teacher-ckpt must be an existing checkpoint file but got 'missing.ckpt'."),
    (["--steps", "0"], {}, "fit.steps must be an integer >= 1 but got 0."),
    (["--objective", "distil"], {}, "--objective must be one of {'regression', 'preferences'} but got 'distil'."),
    ([], {"studnet": {"depth": 2}},
     "distill config key must be one of {'data', 'fit', 'objective', 'seed', 'student', 'tracking'} but got "
     "'studnet'."),
    ([], {"fit": {"batch_size": 0}}, "fit.batch_size must be an integer >= 1 but got 0."),
    (["--objective", "regression"], {"fit": {"batch_size": 1}},
     "fit.batch_size must be an integer >= 2 for RewardRegression but got 1."),
    ([], {"student": {"depth": 0}}, "student.depth must be an integer >= 1 but got 0."),
    ([], {"objective": {"class_path": "ddt_lightning.distill.TeacherPreferences", "init_args": {"temperature": -1}}},
     "objective.temperature must be a finite number > 0 but got -1."),
    ([], {"data": {"class_path": "ddt_lightning.data.GymPreferenceDataModule",
                   "init_args": {**tiny_data_settings(features=[0, 1, 2]), "cache_dir": None}}},
     "data must be a data module with the teacher's 2 input features but got 3."),
])
def test_a_bad_input_fails_in_one_line_with_status_2_before_any_run(flags, changes, message, tree_teacher,
                                                                     in_tmp_path, monkeypatch, capsys):
    config = tiny_config(in_tmp_path, **changes)
    argv = ["--teacher-ckpt", str(tree_teacher), "--config", str(config), *flags]
    monkeypatch.setattr(sys, "argv", ["ddt-lightning", "distill", *argv])
    with pytest.raises(SystemExit) as exit_info:
        entry.main()
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == f"error: {message}\n"
    # Nothing was started: no store was even created.
    assert not (in_tmp_path / "mlruns").exists()


@pytest.mark.parametrize(("path", "objective", "depth"), [(DISTILL_CARTPOLE, "TeacherPreferences", 2),
                                                          (DISTILL_MNIST, "TeacherPreferences", 6)])
def test_the_shipped_configs_load(path, objective, depth):
    config = load_distill_config(path)
    assert config.objective_name == objective and config.student["depth"] == depth
    assert config.data is not None
