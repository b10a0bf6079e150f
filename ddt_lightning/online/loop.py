"""The online loop, one round at a time: collect, propose, select, save, label, refit, log.

Files of a call (the folder ``<out_dir>/<parent run id>``, tagged on the parent run):

- ``round_NNN.queries.npz``: the round's trajectories and chosen pairs, written before the labeller is asked
  (their labels are placeholders); a resumed round asks again for exactly these pairs.
- ``round_NNN.npz``: every label so far, with the trajectories they index and the held-out pairs, in the
  project's ``.npz`` format (``split``: the labelled pairs train, the held-out pairs val and test), so
  ``fit --data ddt_lightning.data.NpzPreferenceDataModule --data.path round_NNN.npz`` refits the round.
- ``round_NNN.ckpt``: the round's reward (member 0, fit on every label), readable by ``explain`` and ``policy``.
- ``round_NNN.ensemble.pt`` and ``round_NNN.policy.zip``: the weights the next round starts from.
- ``state.json``: the last finished round.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ddt_lightning.checks import require
from ddt_lightning.checkpoints import write_reward_checkpoint
from ddt_lightning.data import GymPreferenceDataModule, NpzPreferenceDataModule, PreferenceDataModule
from ddt_lightning.data.npz import load_preferences_npz, save_preferences_npz
from ddt_lightning.data.pairs import count_distinct_pairs
from ddt_lightning.data.splits import SPLIT_CODES
from ddt_lightning.data.trajectories import PreferencePairs, TrajectorySet
from ddt_lightning.diagnostics.alignment import held_out_epic, pair_accuracy, test_pair_batch
from ddt_lightning.diagnostics.held_out import held_out_data
from ddt_lightning.interrupt import DeferredInterrupt
from ddt_lightning.online.config import OnlineConfig
from ddt_lightning.online.ensemble import TreeEnsemble
from ddt_lightning.online.fitting import FitSettings, bootstrap_weights, fit_ensemble, member_returns, pair_batch
from ddt_lightning.online.labellers import Labeller
from ddt_lightning.online.pool import append_trajectories
from ddt_lightning.online.queries import Queries, propose_pairs, unlabelled
from ddt_lightning.online.runs import create_round, finish_round, log_curves, round_runs
from ddt_lightning.online.selection import Predictions, QuerySelector, RandomSelection
from ddt_lightning.policy.evaluation import StateBox
from ddt_lightning.policy.runs import Parent
from ddt_lightning.reward import LearnedReward
from ddt_lightning.reward.loading import build_object
from ddt_lightning.tree import SoftDecisionTree
from ddt_lightning.tracking import ended_on_error

STATE_FILE = "state.json"


def round_path(folder: Path, round_index: int, suffix: str) -> Path:
    """The round's file ``round_NNN<suffix>`` in the call's folder."""
    return folder / f"round_{round_index:03d}{suffix}"


def round_generator(seed: int, round_index: int, purpose: int) -> torch.Generator:
    """A generator of its own for each (seed, round, purpose): candidates, selection order and bootstraps."""
    return torch.Generator().manual_seed(((seed * 1_000 + round_index) * 10 + purpose) % 2**63)


def with_seed(config: dict[str, Any], seed: int, base: type, arg: str) -> dict[str, Any]:
    """A class_path config (the section ``arg``) with ``init_args.seed`` set to ``seed`` when its class takes a seed."""
    import inspect

    from ddt_lightning.reward_nets import imported_subclass

    cls = imported_subclass(config["class_path"], base, f"{arg}.class_path")
    if "seed" not in inspect.signature(cls).parameters:
        return config
    return {"class_path": config["class_path"], "init_args": {**config["init_args"], "seed": seed}}


@dataclass
class RoundRow:
    """One finished round's numbers, as the console table and ``online/results.json`` show them."""

    round: int
    labels: int
    new_labels: int
    ties_share: float
    pref_acc: float | None  # None: no answer kept yet, nothing to evaluate
    pref_acc_hard: float | None
    epic_distance: float | None
    true_return: float | None
    seconds: float


class OnlineLoop:
    """The rounds of one ``online`` call; everything is built and checked here, before any run exists.

    Raises:
        ConfigError: for a bad class config, a selection rule's bad setting, or a budget larger than the candidates
            a round can propose.
    """

    def __init__(self, config: OnlineConfig) -> None:
        self.config = config
        self.parent: Parent | None = None
        self.folder = Path()
        self.data_config = with_seed(config.data, config.seed, PreferenceDataModule, "data")
        self.data: PreferenceDataModule = build_object(self.data_config, PreferenceDataModule, "data")
        self.data.setup("fit")
        self.selector: QuerySelector = build_object(config.selection, QuerySelector, "selection")
        require(config.policy.timesteps == 0 or isinstance(self.data, GymPreferenceDataModule), "policy.timesteps",
                "0 for data made in no gymnasium env (GymPreferenceDataModule's)", config.policy.timesteps)
        require(config.policy.reward == "tree" or self.selector.ensemble_size >= 2, "policy.reward",
                "tree unless the selection rule fits bootstrap trees (DisagreementSelection)",
                config.policy.reward)
        self.labeller: Labeller = build_object(with_seed(config.labeller, config.seed, Labeller, "labeller"), Labeller,
                                               "labeller")
        self.fit = FitSettings(**config.fit)
        self.budgets = config.budgets()
        self.template = SoftDecisionTree(input_dim=self.data.input_dim, **config.reward_net)
        self.ensemble = TreeEnsemble(self.template, 1 + self.selector.ensemble_size, seed=config.seed)
        self.snippet_length = int(self._snippet_length())
        self.trajectories: TrajectorySet = self.data.trajectories
        self.split: torch.Tensor = self.data.trajectory_split.clone()
        held_out = self.data.trajectory_split[self.data.pairs.trajectory[:, 0]] != SPLIT_CODES["train"]
        self.held_out = self.data.pairs.select(held_out)
        self.labelled: PreferencePairs | None = None
        self.policy = None
        self.rows: list[RoundRow] = []
        self.check_budgets()

    def check_budgets(self) -> None:
        """Fail in one line when a round's candidates (budget x candidate_factor) outnumber the pairs it can draw."""
        factor = self.config.candidate_factor
        pool = count_distinct_pairs(self.trajectories.lengths[self.split == SPLIT_CODES["train"]], self.snippet_length)
        policy = self.config.policy
        new = count_distinct_pairs(torch.full((policy.trajectories,), policy.horizon), self.snippet_length)
        # Policy rounds draw from their new trajectories, every one of the policy horizon (the env never ends
        # early); other rounds draw from the pool, which also holds the pairs labelled before.
        for round_index, budget in enumerate(self.budgets):
            from_new = round_index > 0 and policy.timesteps > 0
            available = new if from_new else pool - (0 if policy.timesteps > 0 else sum(self.budgets[:round_index]))
            where = "the round's new trajectories" if from_new else "the pool not labelled before"
            require(budget * factor <= available, "the candidates (label budget x candidate_factor)",
                    f"<= the {available} distinct snippet pairs of {where} (round {round_index})", budget * factor)

    def attach(self, parent: Parent, folder: Path) -> None:
        """Run under ``parent``, with the round files in ``folder``."""
        self.parent, self.folder = parent, folder

    def _snippet_length(self) -> int:
        length = getattr(self.data, "snippet_length", None)
        require(isinstance(length, int), "data", "a data module with a snippet_length (the queries' snippets)",
                type(self.data).__name__)
        return length

    # --- resume -------------------------------------------------------------------------------------------------

    def finished_round(self) -> int:
        """The last finished round (-1 when none), from ``state.json`` and the parent's FINISHED round runs."""
        state_path = self.folder / STATE_FILE
        if not state_path.is_file():
            return -1
        finished = int(json.loads(state_path.read_text())["finished"])
        runs = round_runs(self.parent)
        # A round whose files were written but whose run did not finish is redone from the round before it.
        while finished >= 0 and finished not in runs:
            finished -= 1
        return finished

    def restore(self, round_index: int) -> None:
        """Take up the state that round ``round_index`` ended with: labels, trajectories, weights, policy."""
        trajectories, pairs, split = load_preferences_npz(round_path(self.folder, round_index, ".npz"))
        self.trajectories, self.split = trajectories, split
        train = split[pairs.trajectory[:, 0]] == SPLIT_CODES["train"]
        self.labelled, self.held_out = pairs.select(train), pairs.select(~train)
        self.ensemble.load_state_dict(torch.load(round_path(self.folder, round_index, ".ensemble.pt"),
                                                 weights_only=True))
        rows = json.loads((self.folder / STATE_FILE).read_text()).get("rows", [])
        self.rows = [RoundRow(**row) for row in rows if row["round"] <= round_index]
        policy_file = round_path(self.folder, round_index, ".policy.zip")
        if self.config.policy.timesteps > 0 and policy_file.is_file():
            self._policy(self._tree_reward(round_path(self.folder, round_index, ".ckpt"))).load(policy_file)

    # --- one round ----------------------------------------------------------------------------------------------

    def run(self, interrupt: DeferredInterrupt, on_round: Any,
            until: Callable[[list[RoundRow]], bool] | None = None) -> list[RoundRow]:
        """Every round after the last finished one; ``on_round(row)`` after each; stops early once ``until(rows)``."""
        start = self.finished_round() + 1
        if start > 0:
            self.restore(start - 1)
        for round_index in range(start, self.config.rounds):
            interrupt.check()
            row = self.run_round(round_index, interrupt)
            self.rows.append(row)
            state = {"finished": round_index, "rows": [vars(r) for r in self.rows]}
            (self.folder / STATE_FILE).write_text(json.dumps(state, indent=1))
            # The round's answers are in its round file now.
            for suffix in (".queries.npz", ".answers.npz"):
                round_path(self.folder, round_index, suffix).unlink(missing_ok=True)
            on_round(row)
            if until is not None and until(self.rows):
                break
        return self.rows

    def run_round(self, round_index: int, interrupt: DeferredInterrupt) -> RoundRow:
        """Collect, propose, select, save, label, refit, evaluate and log one round."""
        started = time.perf_counter()
        new = self.answers(round_index, interrupt)
        self.labelled = new if self.labelled is None else PreferencePairs.concat([self.labelled, new])
        interrupt.check()
        run_id = create_round(self.parent, round_index, {"budget": self.budgets[round_index],
                                                          "selection": self.config.selection["class_path"]})
        with ended_on_error(self.parent.client, run_id):
            metrics, held_out, true_return, files = self.refit_and_evaluate(round_index, new, interrupt)
        finish_round(self.parent, run_id, metrics, files)
        curves = {key: value for key, value in (("pref_acc", held_out["pref_acc"]),
                                                ("epic_distance", held_out.get("epic_distance")),
                                                ("true_return", true_return)) if value is not None}
        log_curves(self.parent, len(self.labelled), curves)
        return RoundRow(round_index, len(self.labelled), len(new), metrics["labels/ties_share"],
                        held_out["pref_acc"], held_out["pref_acc_hard"], held_out.get("epic_distance"), true_return,
                        time.perf_counter() - started)

    def answers(self, round_index: int, interrupt: DeferredInterrupt) -> PreferencePairs:
        """The round's answered pairs: read back when a stopped call got them already, else chosen (or read back
        when they were saved), asked, and saved at once."""
        answers_file = round_path(self.folder, round_index, ".answers.npz")
        if answers_file.is_file():
            self.trajectories, new, self.split = load_preferences_npz(answers_file)
            return new
        pending = round_path(self.folder, round_index, ".queries.npz")
        if pending.is_file():
            self.trajectories, saved, self.split = load_preferences_npz(pending)
            queries = Queries.of(saved)
        else:
            queries = self.choose(round_index)
            placeholder = queries.with_labels(torch.full((len(queries),), 0.5))
            save_preferences_npz(pending, self.trajectories, placeholder, self.split)
        interrupt.check()
        self.labeller.start_round(round_index)
        self.labeller.check_interrupt = interrupt.check  # a labeller that waits (for a person) checks it meanwhile
        labels = self.labeller.label(self.trajectories, queries)
        require(labels.shape == (len(queries),), "the labeller's answer", f"{len(queries)} labels", tuple(labels.shape))
        answered = ~torch.isnan(labels)
        new = queries.select(answered).with_labels(labels[answered])
        # Saved before anything else runs: a call stopped from here on loses no answer.
        save_preferences_npz(answers_file, self.trajectories, new, self.split)
        return new

    def refit_and_evaluate(self, round_index: int, new: PreferencePairs, interrupt: DeferredInterrupt
                           ) -> tuple[dict[str, float], dict[str, float | None], float | None, list[Path]]:
        """Write the round file, refit, write the checkpoint, evaluate, and train the policy."""
        data_file = round_path(self.folder, round_index, ".npz")
        every_pair = PreferencePairs.concat([self.labelled, self.held_out])
        save_preferences_npz(data_file, self.trajectories, every_pair, self.split)
        fit = self.refit(round_index)
        tree = self.ensemble.member(0).eval()
        checkpoint = round_path(self.folder, round_index, ".ckpt")
        write_reward_checkpoint(checkpoint, tree, self.data_config, self.fit.lr, self.fit.weight_decay)
        # With no answer kept yet (every pair so far skipped) the round file has no training pairs, which a data
        # module refuses; the tree is the starting one, and the round has no held-out numbers.
        held_out = self.evaluate(tree, data_file) if len(self.labelled) else dict.fromkeys(
            ("pref_acc", "pref_acc_hard", "epic_distance"))
        metrics = {"train/loss": fit["loss"], "time/fit_seconds": fit["seconds"],
                   "labels/total": len(self.labelled), "labels/round": len(new),
                   "labels/ties_share": float((new.labels == 0.5).float().mean()) if len(new) else 0.0,
                   **{f"held_out/{key}": value for key, value in held_out.items() if value is not None}}
        true_return = None
        if self.config.policy.timesteps > 0:
            interrupt.check()
            evaluation = self.train_policy(round_index, checkpoint, interrupt)
            true_return = evaluation.true_return_mean
            metrics.update(evaluation.metrics("policy/"))
        torch.save(self.ensemble.state_dict(), round_path(self.folder, round_index, ".ensemble.pt"))
        return metrics, held_out, true_return, [data_file, checkpoint]

    def choose(self, round_index: int) -> Queries:
        """The round's queries: candidates from its trajectories, ranked by the rule (random while nothing is
        labelled: there is no reward to rank by)."""
        budget = self.budgets[round_index]
        train_ids = torch.nonzero(self.split == SPLIT_CODES["train"]).flatten()
        new_ids = None
        if round_index > 0 and self.policy is not None:
            episodes = self.policy.collect(round_index)
            first_new = self.trajectories.num_trajectories
            features = self.data.observation_features(torch.from_numpy(episodes.states))
            lengths = torch.from_numpy(episodes.valid.sum(1))
            self.trajectories = append_trajectories(self.trajectories, features, lengths,
                                                    torch.from_numpy(episodes.rewards).float())
            self.split = torch.cat((self.split, torch.full((len(lengths),), SPLIT_CODES["train"])))
            train_ids = new_ids = torch.arange(first_new, self.trajectories.num_trajectories)
        wanted = budget * self.config.candidate_factor
        labelled = None if self.labelled is None else Queries.of(self.labelled)
        # Drawn from the pool, the candidates may hold labelled pairs: draw that many more, then take them out.
        # The draw is the rule's neither, so every rule sees the same candidates but for pairs it labelled.
        extra = len(labelled) if labelled is not None and new_ids is None else 0
        candidates = propose_pairs(self.trajectories, train_ids, wanted + extra, self.snippet_length,
                                   round_generator(self.config.seed, round_index, 1))
        candidates = candidates.select(torch.nonzero(unlabelled(candidates, labelled)).flatten()[:wanted])
        order = round_generator(self.config.seed, round_index, 2)
        if self.labelled is None or not len(self.labelled):
            return candidates.select(RandomSelection().select(Predictions(torch.zeros(len(candidates), 2),
                                                                          torch.zeros(len(candidates), 2)),
                                                              budget, order))
        return candidates.select(self.selector.select(self.predict(candidates), budget, order))

    @torch.no_grad()
    def predict(self, candidates: Queries) -> Predictions:
        """The candidates' predicted returns by the round's tree and by every ensemble member."""
        batch = pair_batch(self.trajectories, candidates.with_labels(torch.zeros(len(candidates))))
        soft, hard = member_returns(self.ensemble, batch), member_returns(self.ensemble, batch, hard=True)
        members = self.ensemble.size > 1
        return Predictions(soft[0], hard[0], soft[1:] if members else None, hard[1:] if members else None)

    def refit(self, round_index: int) -> dict[str, float]:
        """Fit the round's tree (every label) and the bootstrap members (resampled labels), warm-started."""
        if not len(self.labelled):
            return {"loss": float("nan"), "seconds": 0.0}  # nothing answered yet: the trees stay as they are
        weights = bootstrap_weights(len(self.labelled), self.ensemble.size,
                                    round_generator(self.config.seed, round_index, 3))
        return fit_ensemble(self.ensemble, pair_batch(self.trajectories, self.labelled), weights, self.fit)

    def evaluate(self, tree: SoftDecisionTree, data_file: Path) -> dict[str, float | None]:
        """Held-out preference accuracy (soft and hard) and EPIC to the true reward, on the round file's test split,
        as the alignment report computes them."""
        data = held_out_data(NpzPreferenceDataModule(str(data_file)))
        pairs = test_pair_batch(data)
        epic = held_out_epic(tree, data, seed=self.config.seed) if data.state_true_reward is not None else None
        return {"pref_acc": pair_accuracy(tree, pairs), "pref_acc_hard": pair_accuracy(tree.hard_reward, pairs),
                "epic_distance": epic}

    # --- the policy ---------------------------------------------------------------------------------------------

    def _tree_reward(self, checkpoint: Path) -> LearnedReward:
        return LearnedReward(self.ensemble.member(0).eval(), self.data_config, str(checkpoint))

    def _policy_reward(self, checkpoint: Path) -> LearnedReward:
        if self.config.policy.reward == "tree":
            return self._tree_reward(checkpoint)
        from ddt_lightning.online.policy import EnsembleMeanReward

        return LearnedReward(EnsembleMeanReward(self.ensemble, self.config.policy.std_bonus).eval(),
                             self.data_config, str(checkpoint))

    def _policy(self, reward: LearnedReward):
        if self.policy is None:
            from ddt_lightning.online.policy import ContinuedPPO

            self.policy = ContinuedPPO(self.config.policy, self.data.env_id, self.data.true_reward, reward,
                                       self.config.seed)
        return self.policy

    def train_policy(self, round_index: int, checkpoint: Path, interrupt: DeferredInterrupt):
        """Continue PPO on the round's reward (a Ctrl-C stops it at the next vector step), save it, and evaluate it
        by the true reward."""
        reward = self._policy_reward(checkpoint)
        policy = self._policy(reward)
        policy.learn(reward, self.config.policy.timesteps, interrupt.check)
        policy.save(round_path(self.folder, round_index, ".policy.zip"))
        judge = self._tree_reward(checkpoint)
        train_states = self.trajectories.states[self.trajectories.state_index[self.split == SPLIT_CODES["train"]]]
        return policy.evaluate(judge, StateBox.of(train_states.flatten(0, 1).flatten(1)))


def summary_table(rows: list[RoundRow]) -> str:
    """The console table: one line per round."""
    lines = [f"{'round':>5}  {'labels':>6}  {'ties':>5}  {'pref_acc':>8}  {'hard':>6}  {'EPIC':>6}  {'return':>7}  "
             f"{'seconds':>7}"]
    for row in rows:
        lines.append(f"{row.round:>5}  {row.labels:>6}  {row.ties_share:>5.0%}  {_number(row.pref_acc, '.3f'):>8}  "
                     f"{_number(row.pref_acc_hard, '.3f'):>6}  {_number(row.epic_distance, '.3f'):>6}  "
                     f"{_number(row.true_return, '.1f'):>7}  {row.seconds:>7.1f}")
    return "\n".join(lines)


def _number(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def round_line(row: RoundRow) -> str:
    """One line per finished round, for the progress bar."""
    parts = [f"round {row.round}: {row.labels} labels (+{row.new_labels}, {row.ties_share:.0%} ties)",
             f"pref_acc {_number(row.pref_acc, '.3f')}"]
    if row.epic_distance is not None:
        parts.append(f"EPIC {row.epic_distance:.3f}")
    if row.true_return is not None:
        parts.append(f"true return {row.true_return:.1f}")
    parts.append(f"{row.seconds:.1f} s")
    return "  ".join(parts)


def results(rows: list[RoundRow]) -> dict[str, Any]:
    """``online/results.json``: every round's numbers."""
    return {"rounds": [vars(row) for row in rows]}

