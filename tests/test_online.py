"""The online loop's parts against hand-worked values, and ``ddt-lightning online`` end to end on a tiny CartPole:
round files, MLflow runs, a refit of a round with ``fit``, resume after an interrupt, and the bad-input lines."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
import yaml
from mlflow.tracking import MlflowClient

from conftest import REPO, THIRDS_STATES, thirds_tree, tiny_data_settings
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.online.command import main
from ddt_lightning.online.ensemble import TreeEnsemble
from ddt_lightning.online.fitting import bootstrap_weights, ensemble_loss, member_returns, pair_batch
from ddt_lightning.online.labellers import Labeller, SyntheticLabeller
from ddt_lightning.online.queries import Queries, propose_pairs, unlabelled
from ddt_lightning.online.schedule import round_budgets
from ddt_lightning.online.selection import (
    DisagreementSelection, Predictions, RandomSelection, UncertaintySelection, decided_share, top_scores,
)
from ddt_lightning.preference import bradley_terry_loss, snippet_returns
from ddt_lightning.tree import SoftDecisionTree

ONLINE_CARTPOLE = REPO / "configs" / "online_cartpole.yaml"


# --- selection rules --------------------------------------------------------------------------------------------

def test_uncertainty_picks_the_pairs_nearest_a_tie():
    # Return differences 3, -0.1, 2, 0.5, -4: sigmoid nearest 0.5 are -0.1, then 0.5, then 2.
    tree = torch.tensor([[3.0, 0.0], [1.0, 1.1], [2.0, 0.0], [0.5, 0.0], [0.0, 4.0]])
    predictions = Predictions(tree, tree.round())
    chosen = UncertaintySelection().select(predictions, 3, torch.Generator().manual_seed(0))
    assert chosen.tolist() == [1, 3, 2]


def test_the_docs_selector_of_ones_own_asks_the_widest_gaps_first():
    import re

    page = (REPO / "docs" / "online.md").read_text(encoding="utf-8")
    code = next(block for block in re.findall(r"```python\n(.*?)```", page, flags=re.S) if "QuerySelector" in block)
    namespace: dict = {}
    exec(compile(code, "docs/online.md", "exec"), namespace)
    # Gaps 3, 0.1, 2, 0.5, 4: the widest first.
    tree = torch.tensor([[3.0, 0.0], [1.0, 1.1], [2.0, 0.0], [0.5, 0.0], [0.0, 4.0]])
    chosen = namespace["LargestGap"]().select(Predictions(tree, tree.round()), 3, torch.Generator().manual_seed(0))
    assert chosen.tolist() == [4, 0, 2]


def test_uncertainty_that_discounts_ties_asks_a_predicted_tie_last():
    # Pair 1 is nearest 0.5 but its hard returns tie (2 = 2); the discounted rule asks pairs 3 and 2 first.
    soft = torch.tensor([[3.0, 0.0], [1.0, 1.1], [2.0, 0.0], [0.5, 0.0]])
    hard = torch.tensor([[3.0, 0.0], [2.0, 2.0], [2.0, 0.0], [1.0, 0.0]])
    chosen = UncertaintySelection(discount_ties=True).select(Predictions(soft, hard), 2,
                                                             torch.Generator().manual_seed(0))
    assert chosen.tolist() == [3, 2]


def test_disagreement_of_identical_members_is_zero_and_falls_back_to_the_seeded_random_order():
    returns = torch.randn(1, 40, 2).expand(4, 40, 2)
    predictions = Predictions(returns[0], returns[0].round(), returns, returns.round())
    rule = DisagreementSelection(ensemble_size=4)
    assert torch.equal(rule.scores(predictions), torch.zeros(40))
    chosen = rule.select(predictions, 10, torch.Generator().manual_seed(7))
    random = RandomSelection().select(predictions, 10, torch.Generator().manual_seed(7))
    assert chosen.tolist() == random.tolist() == torch.randperm(40, generator=torch.Generator().manual_seed(7))[
        :10].tolist()


def test_disagreement_is_the_variance_of_the_members_preference_probabilities():
    # Two members: pair 0 gets p = sigmoid(0) = 0.5 and sigmoid(2); pair 1 agrees exactly.
    members = torch.tensor([[[0.0, 0.0], [1.0, 0.0]], [[2.0, 0.0], [1.0, 0.0]]])
    predictions = Predictions(members[0], members[0], members, members)
    p = torch.sigmoid(torch.tensor([0.0, 2.0]))
    expected = ((p - p.mean()) ** 2).mean()
    assert torch.allclose(DisagreementSelection(2).scores(predictions), torch.stack((expected, torch.tensor(0.0))))


def test_score_ties_are_broken_by_the_generator_not_by_position():
    scores = torch.tensor([1.0, 0.0, 1.0, 1.0, 0.0])
    orders = {tuple(top_scores(scores, 3, torch.Generator().manual_seed(seed)).tolist()) for seed in range(20)}
    assert all(set(order) == {0, 2, 3} for order in orders) and len(orders) > 1


def test_disagreement_that_discounts_ties_weighs_by_the_share_of_members_that_decide():
    # Four members: pair 0's hard returns tie in members 1-3, pair 1's in none. The tree's own hard returns tie on
    # pair 1 only, so a rule reading them in place of the members' gets the shares the other way round.
    soft = torch.tensor([[[0.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [2.0, 0.0]], [[2.0, 0.0], [0.0, 2.0]],
                         [[3.0, 0.0], [1.0, 1.5]]])
    hard = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[1.0, 1.0], [1.0, 0.0]], [[2.0, 2.0], [0.0, 2.0]],
                         [[0.0, 0.0], [2.0, 1.0]]])
    assert decided_share(hard).tolist() == [0.25, 1.0]
    tree_hard = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    predictions = Predictions(soft[0], tree_hard, soft, hard)
    plain = DisagreementSelection(4).scores(predictions)
    discounted = DisagreementSelection(4, discount_ties=True).scores(predictions)
    torch.testing.assert_close(discounted, plain * torch.tensor([0.25, 1.0]))


def test_a_budget_of_every_candidate_selects_them_all():
    soft = torch.tensor([[0.0, 1.0], [2.0, 0.0], [1.0, 1.0], [0.5, 0.0], [3.0, 1.0]])
    chosen = UncertaintySelection().select(Predictions(soft, soft), 5, torch.Generator().manual_seed(0))
    assert sorted(chosen.tolist()) == [0, 1, 2, 3, 4]


# --- the batched ensemble ---------------------------------------------------------------------------------------

def test_the_ensemble_computes_what_k_separate_trees_with_the_same_weights_compute():
    torch.manual_seed(0)
    trees = [SoftDecisionTree(3, depth=3, num_classes=4, reward_range=(-1.0, 2.0), beta=1.5, learn_beta=True)
             for _ in range(4)]
    with torch.no_grad():
        for tree in trees:
            tree.leaf_logits.normal_()
            tree.log_beta.add_(torch.randn(()))
    ensemble = TreeEnsemble.from_trees(trees)
    states = torch.randn(6, 5, 3)
    soft, hard = ensemble(states), ensemble.hard_reward(states)
    assert soft.shape == hard.shape == (4, 6, 5)
    for k, tree in enumerate(trees):
        torch.testing.assert_close(soft[k], tree(states), rtol=1e-6, atol=1e-6)
        assert torch.equal(hard[k], tree.hard_reward(states))
        torch.testing.assert_close(ensemble.member(k)(states), tree(states), rtol=0, atol=0)


def tiny_pair_batches(tiny_cartpole) -> tuple:
    """The tiny CartPole's training pairs as one :func:`pair_batch` and as the Lightning fit's padded batch."""
    from ddt_lightning.data.batches import PairBatches

    data = tiny_cartpole.data()
    data.setup("fit")
    pairs = data.split_pairs("train")
    return data, pairs, pair_batch(data.trajectories, pairs), PairBatches(data.trajectories, pairs)[
        torch.arange(len(pairs))]


def test_the_ensemble_loss_is_the_sum_of_each_members_weighted_loss(tiny_cartpole):
    data, pairs, batch, direct = tiny_pair_batches(tiny_cartpole)
    # Each distinct state once, fewer than the steps, and each snippet's step count is its length.
    assert batch["states"].shape[0] == torch.unique(batch["states"], dim=0).shape[0] < int(direct["mask"].sum())
    assert batch["step_counts"].to_dense().sum(1).tolist() == direct["mask"].sum(-1).flatten().tolist()
    torch.testing.assert_close(batch["step_counts_t"].to_dense(), batch["step_counts"].to_dense().T, rtol=0, atol=0)
    ensemble = TreeEnsemble(SoftDecisionTree(2, depth=2), 3, seed=0)
    weights = bootstrap_weights(batch["labels"].shape[0], 3, torch.Generator().manual_seed(1))
    assert torch.equal(weights[0], torch.ones(60)) and weights[1:].sum(1).tolist() == [60.0, 60.0]
    per_member, members = [], [ensemble.member(k) for k in range(3)]
    for k, member in enumerate(members):
        # Each member's returns summed step by step over the snippets' own states, as the Lightning fit sums them.
        returns = snippet_returns(member(direct["states"].flatten(3)), direct["mask"])
        torch.testing.assert_close(member_returns(ensemble, batch)[k], returns, rtol=1e-5, atol=1e-5)
        per_member.append(bradley_terry_loss(returns[:, 0], returns[:, 1], batch["labels"], weights[k]))
    loss = ensemble_loss(ensemble, batch, weights)
    torch.testing.assert_close(loss, torch.stack(per_member).sum())
    # The sparse sum's backward gives each member the gradient of its own loss.
    loss.backward()
    torch.stack(per_member).sum().backward()
    for k, member in enumerate(members):
        torch.testing.assert_close(ensemble.weight.grad[k], member.nodes.weight.grad, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(ensemble.leaf_logits.grad[k], member.leaf_logits.grad, rtol=1e-4, atol=1e-6)


def test_the_members_hard_returns_are_their_hard_rewards_summed_and_the_same_for_any_step_order(tiny_cartpole):
    _, _, batch, direct = tiny_pair_batches(tiny_cartpole)
    ensemble = TreeEnsemble(SoftDecisionTree(2, depth=2, num_classes=3), 3, seed=0)
    for k in range(3):
        expected = snippet_returns(ensemble.member(k).hard_reward(direct["states"].flatten(3)), direct["mask"])
        torch.testing.assert_close(member_returns(ensemble, batch, hard=True)[k], expected, rtol=1e-6, atol=1e-6)
    # Two snippets of the same hard classes in another order (2/3, 1, 1, 1/3, 1/3 and 1/3, 1, 2/3, 1, 1/3):
    # equal returns, a predicted tie.
    thirds = TreeEnsemble.from_trees([thirds_tree()])
    trajectories = TrajectorySet.from_padded(torch.tensor(THIRDS_STATES)[..., None])
    pair = PreferencePairs(trajectory=torch.tensor([[0, 1]]), start=torch.zeros(1, 2, dtype=torch.long),
                           length=torch.full((1, 2), 5), labels=torch.tensor([1.0]))
    returns = member_returns(thirds, pair_batch(trajectories, pair), hard=True)
    assert returns[0, 0, 0].item() == returns[0, 0, 1].item() == pytest.approx(10 / 3)
    assert decided_share(returns).tolist() == [0.0]


# --- schedules, candidates and labels ---------------------------------------------------------------------------

def test_budgets_follow_the_schedule_and_sum_to_the_total():
    assert round_budgets(4, per_round=50) == [50, 50, 50, 50]
    # By hand: the first round gets round(share * total) (10 / 4 = 2.5 rounds to 2, 3.6 to 4); the rest is split
    # evenly, the labels left over by rounding down going to the earlier rounds.
    assert round_budgets(4, total=10) == [2, 3, 3, 2]
    assert round_budgets(2, total=10, initial_share=0.36) == [4, 6]
    assert round_budgets(3, total=100, initial_share=0.2, schedule="constant") == [20, 40, 40]
    # Hyperbolic, t = 0 and 1: the 80 after round 0 in proportion 1 : 1/2 = 53.3 : 26.7.
    assert round_budgets(3, total=100, initial_share=0.2, schedule="hyperbolic") == [20, 53, 27]
    # t = 0, 1/2 and 1. Hyperbolic: 1 : 2/3 : 1/2 of 90 is 41.5 : 27.7 : 20.8, rounded to sum 90.
    assert round_budgets(4, total=100, initial_share=0.1, schedule="hyperbolic") == [10, 41, 28, 21]
    # Inverse quadratic 1 / (1 + t^2): 1 : 0.8 : 0.5 of 90 is 39.1 : 31.3 : 19.6.
    assert round_budgets(4, total=100, initial_share=0.1, schedule="inverse_quadratic") == [10, 39, 31, 20]
    assert round_budgets(2, total=10, initial_share=0.5, schedule="inverse_quadratic") == [5, 5]  # one round left


def _trajectories() -> TrajectorySet:
    # Two trajectories of 6 steps: rewards 1 1 1 0 0 0 and 0 0 1 1 1 1.
    rewards = torch.tensor([[1, 1, 1, 0, 0, 0], [0, 0, 1, 1, 1, 1]], dtype=torch.float32)
    return TrajectorySet.from_padded(torch.randn(2, 6, 2), true_rewards=rewards)


def test_the_synthetic_labeller_prefers_the_higher_true_return_and_answers_a_tie_with_half():
    queries = Queries(torch.tensor([[0, 1], [0, 1], [1, 0]]), torch.tensor([[0, 0], [3, 0], [2, 1]]),
                      torch.full((3, 2), 3))
    # Returns: (3 vs 1), (0 vs 1), (3 vs 2).
    labels = SyntheticLabeller().label(_trajectories(), queries)
    assert labels.tolist() == [1.0, 0.0, 1.0]
    tie = Queries(torch.tensor([[0, 1]]), torch.tensor([[1, 3]]), torch.tensor([[2, 2]]))
    assert SyntheticLabeller().label(_trajectories(), tie).tolist() == [0.5]


def test_candidates_are_distinct_pairs_of_snippets_the_same_for_the_same_seed_and_exclude_labelled_ones():
    trajectories = _trajectories()
    ids = torch.tensor([0, 1])
    # 2 trajectories x 4 snippets of 3 steps: 8 snippets, 28 unordered pairs; ask for all of them.
    first = propose_pairs(trajectories, ids, 28, 3, torch.Generator().manual_seed(3))
    again = propose_pairs(trajectories, ids, 28, 3, torch.Generator().manual_seed(3))
    assert torch.equal(first.trajectory, again.trajectory) and torch.equal(first.start, again.start)
    keys = {frozenset(((int(t0), int(s0)), (int(t1), int(s1))))
            for (t0, t1), (s0, s1) in zip(first.trajectory, first.start)}
    assert len(keys) == 28 and all(len(key) == 2 for key in keys)
    swapped = Queries(first.trajectory[:5].flip(1), first.start[:5].flip(1), first.length[:5])
    assert unlabelled(first, swapped).tolist() == [False] * 5 + [True] * 23


# --- the command end to end -------------------------------------------------------------------------------------

class StopInRoundOne(Labeller):
    """The synthetic labeller, except that it is interrupted the first time round 1 asks (a Ctrl-C while a
    person labels)."""

    calls = 0

    def __init__(self, seed: int = 0) -> None:
        self.inner = SyntheticLabeller(seed=seed)

    def label(self, trajectories, queries):
        """Answer, or stop on the first ask of round 1."""
        type(self).calls += 1
        if type(self).calls == 2:
            raise KeyboardInterrupt
        return self.inner.label(trajectories, queries)


def tiny_online_config(folder: Path, **changes) -> Path:
    """configs/online_cartpole.yaml shrunk to seconds: 2 rounds of 10 labels, a tiny pool, a short PPO."""
    config = yaml.safe_load(ONLINE_CARTPOLE.read_text())
    config.update({"rounds": 2, "labels": {"per_round": 10}, "candidate_factor": 3, "fit": {"steps": 20, "lr": 0.05},
                   "tracking": {"uri": f"sqlite:///{folder}/mlflow.db", "experiment": "online-test"},
                   "out_dir": str(folder / "online")})
    data = tiny_data_settings(num_trajectories=16, horizon=30, num_train_pairs=1, num_val_pairs=10,
                              num_test_pairs=10, cache_dir=folder / "cache")
    data.pop("batch_size")
    config["data"]["init_args"] = data
    config["policy"].update({"timesteps": 128, "horizon": 30, "trajectories": 3, "eval": {"episodes": 2,
                                                                                           "seed": 100}})
    config["policy"]["ppo"].update({"n_envs": 2, "n_steps": 32, "batch_size": 64, "n_epochs": 1})
    config.update(changes)
    path = folder / "online.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


class SkipRoundZero(Labeller):
    """Skips every pair of round 0 (a person who skipped them all on the page), then answers as the synthetic one."""

    def __init__(self) -> None:
        self.round, self.inner = 0, SyntheticLabeller()

    def start_round(self, round_index: int) -> None:
        self.round = round_index

    def label(self, trajectories, queries):
        if self.round == 0:
            return torch.full((len(queries),), math.nan)
        return self.inner.label(trajectories, queries)


def test_a_round_whose_every_pair_was_skipped_finishes_without_held_out_numbers(tmp_path, capsys):
    config = tiny_online_config(tmp_path, labeller={"class_path": f"{__name__}.SkipRoundZero", "init_args": {}},
                                policy={"timesteps": 0})
    assert main(["--config", str(config)]) == 0  # it stopped with "the train split must be non-empty"
    lines = capsys.readouterr().out.splitlines()
    assert "round 0: 0 labels (+0, 0% ties)  pref_acc -" in lines[0]
    table = lines[lines.index("round  labels   ties  pref_acc    hard    EPIC   return  seconds") + 1:]
    assert table[0].split()[:7] == ["0", "0", "0%", "-", "-", "-", "-"]
    assert table[1].split()[:2] == ["1", "10"] and 0.0 <= float(table[1].split()[3]) <= 1.0


def test_a_failure_once_the_parent_run_exists_ends_it_failed(tmp_path, monkeypatch):
    from mlflow import MlflowClient

    from ddt_lightning.online.loop import OnlineLoop

    def broken_attach(self, parent, folder):
        raise RuntimeError("attach failed")

    monkeypatch.setattr(OnlineLoop, "attach", broken_attach)
    with pytest.raises(RuntimeError, match="attach failed"):
        main(["--config", str(tiny_online_config(tmp_path))])
    client = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    (parent,) = client.search_runs([client.get_experiment_by_name("online-test").experiment_id])
    assert parent.info.status == "FAILED"


def test_two_rounds_write_round_files_and_runs_and_resume_after_an_interrupt(tmp_path, capsys):
    StopInRoundOne.calls = 0
    config = tiny_online_config(tmp_path, labeller={"class_path": f"{__name__}.StopInRoundOne", "init_args": {}})
    assert main(["--config", str(config)]) == 130
    err = capsys.readouterr().err
    parent_id = err.split("--resume ")[1].split()[0]
    client = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    assert client.get_run(parent_id).info.status == "KILLED"
    folder = tmp_path / "online" / parent_id
    # Round 0 finished; round 1's queries were saved before the labeller was asked, and not answered.
    assert (folder / "round_000.npz").is_file() and (folder / "round_001.queries.npz").is_file()
    assert not (folder / "round_001.npz").exists()
    saved = yaml.safe_load((folder / "state.json").read_text())
    assert saved["finished"] == 0

    from ddt_lightning.data.npz import load_preferences_npz

    _, pending, _ = load_preferences_npz(folder / "round_001.queries.npz")
    # The rounds are part of the settings: a resume cannot add any.
    assert main(["--config", str(config), "--resume", parent_id, "--rounds", "3"]) == 2
    assert capsys.readouterr().err == ("error: --resume must be a parent run with these settings (rounds (2 there, 3 "
                                       f"here) differ) but got '{parent_id}'.\n")
    assert main(["--config", str(config), "--resume", parent_id]) == 0
    assert client.get_run(parent_id).info.status == "FINISHED"
    # The resumed call keeps round 0's row (the round it took up) beside its own.
    assert [row["round"] for row in json.loads((folder / "state.json").read_text())["rows"]] == [0, 1]
    children = client.search_runs([client.get_run(parent_id).info.experiment_id],
                                  f"tags.`mlflow.parentRunId` = '{parent_id}'")
    assert sorted(run.data.tags["ddt_online.round"] for run in children) == ["0", "1"]
    assert all(run.info.status == "FINISHED" for run in children)
    trajectories, pairs, split = load_preferences_npz(folder / "round_001.npz")
    train = split[pairs.trajectory[:, 0]] == 0
    # Every label of both rounds, and round 1's are the pairs saved before the interrupt.
    assert int(train.sum()) == 20
    assert torch.equal(pairs.trajectory[train][10:], pending.trajectory)
    assert torch.equal(pairs.start[train][10:], pending.start)
    # The held-out pairs (val and test) are the data module's, never counted in a budget.
    assert int((~train).sum()) == 20
    # The parent's curves, against the number of labels.
    history = client.get_metric_history(parent_id, "pref_acc")
    assert [point.step for point in history] == [10, 20]
    assert [point.step for point in client.get_metric_history(parent_id, "true_return")] == [10, 20]
    assert not (folder / "round_001.queries.npz").exists()


def test_without_a_policy_a_resumed_call_ends_with_the_uninterrupted_calls_trees(tmp_path, capsys):
    labeller = {"class_path": f"{__name__}.StopInRoundOne", "init_args": {}}
    ensembles = []
    for name, calls in (("whole", 100), ("stopped", 0)):  # 100: the labeller's second call is never its 2nd
        folder = tmp_path / name
        folder.mkdir()
        StopInRoundOne.calls = calls
        config = str(tiny_online_config(folder, labeller=labeller, policy={"timesteps": 0}))
        if name == "stopped":
            assert main(["--config", config]) == 130
            parent_id = capsys.readouterr().err.split("--resume ")[1].split()[0]
            assert main(["--config", config, "--resume", parent_id]) == 0
        else:
            assert main(["--config", config]) == 0
        (ensemble,) = (folder / "online").glob("*/round_001.ensemble.pt")
        ensembles.append(torch.load(ensemble, weights_only=True))
    assert ensembles[0].keys() == ensembles[1].keys()
    assert all(torch.equal(ensembles[0][key], ensembles[1][key]) for key in ensembles[0])


def test_a_round_refits_with_fit_alone_and_its_checkpoint_is_a_reward(tmp_path):
    config = tiny_online_config(tmp_path, rounds=1, policy={**yaml.safe_load(ONLINE_CARTPOLE.read_text())["policy"],
                                                           "timesteps": 0})
    assert main(["--config", str(config)]) == 0
    (round_file,) = (tmp_path / "online").glob("*/round_000.npz")
    from ddt_lightning.cli import cli_main
    from ddt_lightning.data import NpzPreferenceDataModule
    from ddt_lightning.reward import load_reward

    data = NpzPreferenceDataModule(str(round_file))
    assert len(data.split_pairs("train")) == 10 and len(data.split_pairs("test")) == 10
    cli = cli_main(["fit", "--config", str(REPO / "configs" / "cartpole.yaml"), "--trainer.accelerator=cpu",
                    "--trainer.max_epochs=1", "--trainer.enable_progress_bar=false", "--test_after_fit=false",
                    f"--trainer.logger.init_args.tracking_uri=sqlite:///{tmp_path}/fit.db",
                    "--trainer.logger.init_args.log_model=false",
                    "--data=ddt_lightning.data.NpzPreferenceDataModule", f"--data.path={round_file}"])
    assert cli.trainer.state.finished
    reward = load_reward(round_file.with_suffix(".ckpt"))
    states = torch.tensor([[0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.5, 0.0]])
    ensemble_state = torch.load(round_file.with_name("round_000.ensemble.pt"), weights_only=True)
    tree = SoftDecisionTree(2, depth=2, learn_beta=True)
    tree.nodes.weight.data, tree.nodes.bias.data = ensemble_state["weight"][0], ensemble_state["bias"][0]
    tree.leaf_logits.data, tree.log_beta.data = ensemble_state["leaf_logits"][0], ensemble_state["log_beta"][0]
    torch.testing.assert_close(reward(states), tree(states[:, [0, 2]]).detach())


def test_an_equal_answer_costs_a_label_and_is_kept_as_half_and_a_skip_is_left_out(tmp_path):
    class HalfAndSkip(Labeller):
        def label(self, trajectories, queries):
            labels = torch.full((len(queries),), 0.5)
            labels[0] = math.nan
            return labels

    globals()["HalfAndSkip"] = HalfAndSkip
    HalfAndSkip.__qualname__ = "HalfAndSkip"
    config = tiny_online_config(tmp_path, rounds=1, labeller={"class_path": f"{__name__}.HalfAndSkip"},
                                policy={"timesteps": 0})
    assert main(["--config", str(config)]) == 0
    (state,) = (tmp_path / "online").glob("*/state.json")
    row = json.loads(state.read_text())["rows"][0]
    assert (row["labels"], row["new_labels"], row["ties_share"]) == (9, 9, 1.0)


@pytest.mark.parametrize(("flags", "changes", "message"), [
    (["--rounds", "0"], {}, "rounds must be an integer >= 1 but got 0."),
    (["--labels-per-round", "0"], {}, "--labels-per-round must be an integer >= 1 but got 0."),
    ([], {"labels": {"per_round": [0, 10]}}, "the first round's label budget (labels) must be at least 1 but got 0."),
    ([], {"labels": {"per_round": [10, -1]}}, "labels.per_round must be whole numbers >= 0 but got [10, -1]."),
    (["--selection", "disagreement"], {"selection": {"class_path": "ddt_lightning.online.DisagreementSelection",
                                                     "init_args": {"ensemble_size": 1}}},
     "ensemble_size must be an integer >= 2 but got 1."),
    (["--labels-per-round", "500"], {"candidate_factor": 100},
     "the candidates (label budget x candidate_factor) must be <= the "),
    (["--selection", "best"], {}, "--selection must be one of {'random', 'uncertainty', 'disagreement'} but got "
                                  "'best'."),
    (["--resume", "0123abcd"], {}, "--resume must be the run id of an online parent run in sqlite:///"),
    ([], {"labeller": {"class_path": "ddt_lightning.data.CartPoleUprightReward"}},
     "labeller.class_path must be a Labeller subclass but got 'ddt_lightning.data.CartPoleUprightReward' (a class, "
     "not a Labeller subclass)."),
])
def test_a_bad_input_is_one_line_and_exit_2(flags, changes, message, tmp_path, capsys):
    config = tiny_online_config(tmp_path, **changes)
    assert main(["--config", str(config), *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and message in err


def test_an_out_dir_that_cannot_be_made_fails_before_the_parent_run_is_created(tmp_path, capsys):
    (tmp_path / "taken").write_text("a file, not a folder")
    config = tiny_online_config(tmp_path)
    assert main(["--config", str(config), "--out-dir", str(tmp_path / "taken/online")]) == 2
    assert capsys.readouterr().err == (f"error: --out-dir must be a folder that can be created and written in but got "
                                       f"{str(tmp_path / 'taken/online')!r} (Not a directory).\n")
    config = tiny_online_config(tmp_path, out_dir=str(tmp_path / "taken"))
    assert main(["--config", str(config)]) == 2
    assert capsys.readouterr().err == (f"error: out_dir must be a folder that can be created and written in but got "
                                       f"{str(tmp_path / 'taken')!r} (File exists).\n")
    assert not (tmp_path / "mlflow.db").exists()  # no store opened, so no parent run left RUNNING


def test_a_folder_store_fails_before_the_out_dir_is_made(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("MLFLOW_ALLOW_FILE_STORE", raising=False)
    config = tiny_online_config(tmp_path)
    assert main(["--config", str(config), "--tracking-uri", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert err == ("error: tracking_uri must be a database or server store such as sqlite:///mlruns/mlflow.db "
                   f"(MLflow refuses a folder) but got {str(tmp_path / 'runs')!r}.\n")
    assert not (tmp_path / "online").exists() and not (tmp_path / "runs").exists()


def test_the_ensemble_mean_reward_is_the_bootstrap_members_mean_plus_alpha_std():
    from ddt_lightning.online.policy import EnsembleMeanReward

    trees = []
    for logits in ([0.0, 0.0], [0.0, -100.0], [0.0, 0.0], [-100.0, 0.0]):  # rewards 0.5 (left out), 0, 0.5 and 1
        tree = SoftDecisionTree(2, depth=1)  # classes worth 0 and 1
        with torch.no_grad():
            tree.leaf_logits.copy_(torch.tensor([logits, logits]))
        trees.append(tree)
    states = torch.randn(7, 2)
    # Members 1-3 give 0, 0.5 and 1 everywhere: mean 0.5, population std sqrt(1/6).
    expected = torch.full((7,), 0.5 + 0.5 * (1 / 6) ** 0.5)
    torch.testing.assert_close(EnsembleMeanReward(TreeEnsemble.from_trees(trees), 0.5)(states).detach(), expected)
    torch.testing.assert_close(EnsembleMeanReward(TreeEnsemble.from_trees(trees))(states).detach(),
                               torch.full((7,), 0.5))


def test_selection_flag_keeps_the_configs_settings_of_the_same_rule_and_defaults_another(tmp_path):
    from ddt_lightning.online.config import load_online_config

    config = tiny_online_config(tmp_path, selection={"class_path": "ddt_lightning.online.DisagreementSelection",
                                                     "init_args": {"ensemble_size": 3, "discount_ties": True}})
    same = load_online_config(config, selection="disagreement")
    assert same.selection["init_args"] == {"ensemble_size": 3, "discount_ties": True}
    other = load_online_config(config, selection="uncertainty", labels_per_round=7, seed=4)
    assert other.selection == {"class_path": "ddt_lightning.online.UncertaintySelection", "init_args": {}}
    assert (other.budgets(), other.seed) == ([7, 7], 4)


def test_member_zero_fits_alike_alone_and_beside_five_bootstrap_trees_weight_decay_included(tiny_cartpole):
    from ddt_lightning.online.fitting import FitSettings, fit_ensemble

    data = tiny_cartpole.data()
    data.setup("fit")
    batch = pair_batch(data.trajectories, data.split_pairs("train"))
    template = SoftDecisionTree(2, depth=2, learn_beta=True)
    alone, beside = TreeEnsemble(template, 1, seed=3), TreeEnsemble(template, 6, seed=3)
    assert torch.equal(alone.weight[0], beside.weight[0]) and torch.equal(alone.leaf_logits[0], beside.leaf_logits[0])
    settings = FitSettings(steps=50, lr=0.05, weight_decay=0.01)
    fit_ensemble(alone, batch, bootstrap_weights(60, 1, torch.Generator().manual_seed(0)), settings)
    fit_ensemble(beside, batch, bootstrap_weights(60, 6, torch.Generator().manual_seed(0)), settings)
    for name in ("weight", "bias", "leaf_logits", "log_beta"):
        # One tree's sums and six trees' batched sums round apart in the last bits, and 50 Adam steps (which divide
        # by the gradients' running size) grow that to ~3e-5 on some CPUs' kernels (AVX2 here): the tolerance is
        # above that, and far below what coupled members give (their loss or weight decay scaled by the ensemble's
        # size moves member 0 by more than 1e-3).
        torch.testing.assert_close(getattr(alone, name)[0], getattr(beside, name)[0], rtol=1e-3, atol=2e-4)
    # The reported loss is member 0's, on every label once, whatever the bootstrap members' counts.
    fit = fit_ensemble(beside, batch, bootstrap_weights(60, 6, torch.Generator().manual_seed(0)),
                       FitSettings(steps=1, lr=0.05))
    with torch.no_grad():
        returns = member_returns(beside, batch)[0]
    assert fit["loss"] == pytest.approx(float(bradley_terry_loss(returns[:, 0], returns[:, 1], batch["labels"])))


class CountingLabeller(SyntheticLabeller):
    """The synthetic labeller, counting its calls."""

    calls = 0

    def label(self, trajectories, queries):
        """Answer, and count."""
        type(self).calls += 1
        return super().label(trajectories, queries)


def test_a_stop_after_the_answers_resumes_without_asking_again_and_closes_the_round_run(tmp_path, capsys,
                                                                                         monkeypatch):
    from ddt_lightning.online.loop import OnlineLoop

    CountingLabeller.calls = 0
    refit = OnlineLoop.refit

    def stop_in_round_one(self, round_index):
        if round_index == 1 and not getattr(OnlineLoop, "stopped", False):
            OnlineLoop.stopped = True
            raise KeyboardInterrupt
        return refit(self, round_index)

    monkeypatch.setattr(OnlineLoop, "refit", stop_in_round_one)
    monkeypatch.setattr(OnlineLoop, "stopped", False, raising=False)
    config = tiny_online_config(tmp_path, labeller={"class_path": f"{__name__}.CountingLabeller", "init_args": {}},
                                policy={"timesteps": 0})
    assert main(["--config", str(config)]) == 130
    parent_id = capsys.readouterr().err.split("--resume ")[1].split()[0]
    assert CountingLabeller.calls == 2
    assert main(["--config", str(config), "--resume", parent_id]) == 0
    assert CountingLabeller.calls == 2  # round 1's answers were read back, not asked again
    client = MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    children = client.search_runs([client.get_run(parent_id).info.experiment_id],
                                  f"tags.`mlflow.parentRunId` = '{parent_id}'")
    statuses = sorted((run.data.tags["ddt_online.round"], run.info.status) for run in children)
    assert statuses == [("0", "FINISHED"), ("1", "FINISHED"), ("1", "KILLED")]
    (state,) = (tmp_path / "online").glob("*/state.json")
    assert json.loads(state.read_text())["rows"][-1]["labels"] == 20


def test_bootstrap_members_start_apart_and_each_one_is_the_same_in_any_ensemble_size():
    template = SoftDecisionTree(3, depth=2)
    three, five = TreeEnsemble(template, 3, seed=0), TreeEnsemble(template, 5, seed=0)
    assert not torch.equal(three.weight[1], three.weight[2])
    for name in ("weight", "bias", "leaf_logits"):
        assert torch.equal(getattr(three, name)[2], getattr(five, name)[2]), name


def test_bootstrap_counts_resample_every_label_and_keep_member_zero_at_one():
    weights = bootstrap_weights(4, 2001, torch.Generator().manual_seed(0))
    assert torch.equal(weights[0], torch.ones(4)) and torch.equal(weights[1:].sum(1), torch.full((2000,), 4.0))
    # Each label is drawn once per member on average (a draw that never reaches the last label fails here).
    assert torch.allclose(weights[1:].mean(0), torch.ones(4), atol=0.1)


def test_a_rounds_new_trajectories_index_their_own_states_after_the_pool():
    from ddt_lightning.online.pool import append_trajectories

    pool = TrajectorySet.from_padded(torch.tensor([[[0.0], [1.0], [2.0]], [[3.0], [4.0], [5.0]]]))
    grown = append_trajectories(pool, torch.tensor([[[10.0], [11.0], [12.0]]]), torch.tensor([3]),
                                torch.zeros(1, 3))
    assert grown.states[grown.state_index[2]].flatten().tolist() == [10.0, 11.0, 12.0]
    assert grown.states[grown.state_index[1]].flatten().tolist() == [3.0, 4.0, 5.0]


def test_a_noisy_labellers_round_answers_depend_on_the_seed_and_round_alone():
    trajectories = TrajectorySet.from_padded(torch.zeros(6, 4, 1), true_rewards=torch.arange(24.0).reshape(6, 4))
    queries = Queries(torch.tensor([[0, 1], [2, 3], [4, 5], [1, 0], [3, 2]] * 8), torch.zeros(40, 2, dtype=torch.long),
                      torch.full((40, 2), 4))
    uninterrupted = SyntheticLabeller(temperature=20.0, seed=0)
    uninterrupted.start_round(0)
    uninterrupted.label(trajectories, queries)
    uninterrupted.start_round(1)
    resumed = SyntheticLabeller(temperature=20.0, seed=0)  # a resumed call starts at round 1
    resumed.start_round(1)
    assert torch.equal(uninterrupted.label(trajectories, queries), resumed.label(trajectories, queries))


def test_the_loops_policy_continues_its_step_count_explores_as_set_and_collects_with_round_seeds(monkeypatch):
    import dataclasses

    import numpy as np

    import ddt_lightning.online.policy as online_policy
    from ddt_lightning.online.config import PolicySettings
    from ddt_lightning.reward import LearnedReward

    data = {"class_path": "ddt_lightning.data.GymPreferenceDataModule", "init_args": {"env_id": "CartPole-v1"}}
    reward = LearnedReward(SoftDecisionTree(4, depth=1).eval(), data, "tree")
    settings = PolicySettings(timesteps=128, horizon=20, trajectories=3, exploration=0.0, n_envs=2,
                              ppo={"policy": "MlpPolicy", "n_steps": 32, "batch_size": 32, "n_epochs": 1})
    ppo = online_policy.ContinuedPPO(settings, "CartPole-v1", None, reward, seed=0)
    ppo.learn(reward, 128)
    ppo.learn(reward, 128)
    assert ppo.model.num_timesteps == 256  # the second round goes on from the first's count
    # Exploration 0 keeps the policy's actions; exploration 1 replaces every one by a random action.
    monkeypatch.setattr(ppo.model, "predict", lambda observations, deterministic: (np.full(len(observations), 7), None))
    observations = np.zeros((50, 4), dtype=np.float32)
    assert (ppo.act(observations) == 7).all()
    ppo.settings = dataclasses.replace(settings, exploration=1.0)
    assert set(ppo.act(observations).tolist()) == {0, 1}
    seeds = []
    monkeypatch.setattr(online_policy, "rollout", lambda envs, act, reset_seeds, horizon: seeds.append(reset_seeds))
    ppo.collect(1)
    assert seeds == [[online_policy.COLLECTION_SEED + 3 + i for i in range(3)]]  # round 1 of 3 episodes a round


class RecordingSelection(RandomSelection):
    """The random rule reading two bootstrap members, recording what each round's selection is offered."""

    ensemble_size = 2
    offered: list[tuple[int, int]] = []

    def select(self, predictions, num, generator):
        """Record the number of candidates and of members offered, then choose at random."""
        type(self).offered.append((len(predictions), predictions.members_soft.shape[0]))
        return super().select(predictions, num, generator)


def test_without_a_policy_a_round_draws_its_candidates_from_the_pairs_not_labelled_before_up_to_the_whole_pool(
        tmp_path, capsys):
    import re

    from ddt_lightning.data.npz import load_preferences_npz
    from ddt_lightning.online.queries import pair_keys

    path = tiny_online_config(tmp_path, candidate_factor=2, labels={"per_round": [4, 1000]},
                              selection={"class_path": f"{__name__}.RecordingSelection"})
    config = yaml.safe_load(path.read_text())
    config["data"]["init_args"]["snippet_length"] = 29  # two snippets a trajectory: a pool of some 100 pairs
    config["policy"]["timesteps"] = 0
    path.write_text(yaml.safe_dump(config))
    assert main(["--config", str(path)]) == 2
    # The refusal says what round 1 may draw: the pool's pairs less round 0's 4 labels.
    left = int(re.search(r"<= the (\d+) distinct snippet pairs of the pool not labelled before \(round 1\)",
                         capsys.readouterr().err).group(1))
    assert left == 116  # 8 train trajectories hold 16 snippets and 16 * 15 / 2 = 120 pairs
    config["labels"]["per_round"] = [4, left // 2]  # round 1 takes candidates of every pair not labelled yet
    path.write_text(yaml.safe_dump(config))
    RecordingSelection.offered = []
    assert main(["--config", str(path)]) == 0
    assert RecordingSelection.offered == [(left, 2)]  # every unlabelled pair once, read by the two bootstrap trees
    (folder,) = (tmp_path / "online").iterdir()
    trajectories, pairs, split = load_preferences_npz(folder / "round_001.npz")
    train = split[pairs.trajectory[:, 0]] == 0
    keys = pair_keys(Queries.of(pairs.select(train)))
    assert len(keys) == 4 + left // 2 == len(set(keys))  # no pair of round 0 asked again
    # A smaller round 1 gets exactly budget x candidate_factor candidates, its draw's labelled pairs taken out.
    config["labels"]["per_round"] = [4, 10]
    config["out_dir"] = str(tmp_path / "smaller")
    path.write_text(yaml.safe_dump(config))
    RecordingSelection.offered = []
    assert main(["--config", str(path)]) == 0
    assert RecordingSelection.offered == [(20, 2)]
