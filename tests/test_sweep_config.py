"""Fast sweep checks without training: sweep-file validation, search space, ranking, counts, stale-trial retries."""

from __future__ import annotations

import datetime
import time
from pathlib import Path

import optuna
import pytest
import torch
import yaml
from optuna.distributions import FloatDistribution, IntDistribution
from optuna.trial import TrialState

from ddt_lightning.checks import ConfigError
from ddt_lightning.sweep.command import main
from ddt_lightning.sweep.report import summary_table, trial_line
from ddt_lightning.sweep.config import Objective, StorageSettings, load_sweep_config, merge_configs
from ddt_lightning.sweep.objective import EpochMetrics
from ddt_lightning.sweep.space import config_has_key, override_args, parse_search_param, short_names
from ddt_lightning.sweep.storage import (
    JOURNAL_HEARTBEAT_ATTR, absolute_location, fail_stale_trials, open_storage, record_heartbeat, trial_id,
)
from ddt_lightning.sweep.trials import EPIC_ATTR, TIE_BREAK_ATTR, count_trials, rank_trials
from ddt_lightning.sweep.worker import Session, _next_trial

REPO = Path(__file__).resolve().parents[1]
BASE = {
    "trainer": {"max_epochs": 1, "logger": {"class_path": "ddt_lightning.tracking.MLFlowLogger",
                                            "init_args": {"tracking_uri": "sqlite:///mlruns/mlflow.db"}}},
    "model": {"depth": 2, "lr": 0.001, "learn_beta": False},
    "data": {"class_path": "ddt_lightning.data.GymPreferenceDataModule", "init_args": {"num_train_pairs": 40}},
}
SWEEP = {
    "base_configs": ["base.yaml"],
    "study_name": "unit",
    "n_trials": 2,
    "search_space": {"model.depth": {"type": "int", "low": 1, "high": 3}},
    "sampler": {"name": "tpe", "seed": 0, "n_startup_trials": 1, "multivariate": True, "constant_liar": True},
    "pruner": {"name": "none"},
}


def write_sweep(folder: Path, **changes: object) -> Path:
    """Write ``base.yaml`` and a sweep file with ``changes`` applied to :data:`SWEEP`; return its path."""
    (folder / "base.yaml").write_text(yaml.safe_dump(BASE))
    path = folder / "sweep.yaml"
    path.write_text(yaml.safe_dump({**SWEEP, **changes}))
    return path


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"search_space": {"model.dpeth": {"type": "int", "low": 1, "high": 3}}},
         "error: search_space key 'model.dpeth' must be a key of the base config but got 'model.dpeth'."),
        ({"search_space": {"model.depth": {"type": "int", "low": 3, "high": 1}}},
         r"error: search_space['model.depth'] must be a non-empty range (low <= high) but got [3, 1]."),
        ({"search_space": {"model.lr": {"type": "float", "low": 0.0, "high": 0.1, "log": True}}},
         "error: search_space['model.lr'].low must be > 0 for a log range but got 0.0."),
        ({"search_space": {"model.depth": {"type": "int", "low": 1, "high": 5, "step": 0.5}}},
         "error: search_space['model.depth'].step must be an integer for an int range but got 0.5."),
        ({"search_space": {"model.learn_beta": {"type": "categorical", "choices": []}}},
         "error: search_space['model.learn_beta'].choices must be a non-empty list but got []."),
        ({"search_space": {"model.lr": {"type": "categorical", "choices": [[0.001], [0.01, 0.1]]}}},
         "error: search_space['model.lr'].choices must be a list of numbers, strings, booleans or null (Optuna "
         "cannot store a list or mapping as one choice) but got [[0.001], [0.01, 0.1]]."),
        ({"objective": {"metric": "val/pref_accc"}},
         "error: objective.metric must be one of {'val/loss', 'val/pref_acc', 'val/pref_acc_hard', "
         "'val/return_spearman'} but got 'val/pref_accc'."),
        ({"objective": {"metric": "val/pref_acc", "tie_break_metric": "test/epic_distance"}},
         "error: objective.tie_break_metric must be one of {'val/loss', 'val/pref_acc', 'val/pref_acc_hard', "
         "'val/return_spearman'} but got 'test/epic_distance'."),
        ({"sampler": {"name": "cmaes", "seed": 0}},
         "error: sampler.name must be one of {'tpe', 'random'} but got 'cmaes'."),
        ({"sampler": {"name": "tpe", "seed": 0, "n_startup_trials": 1, "constant_liar": True}},
         "error: sampler.multivariate must be set explicitly for tpe (Optuna 5 changed its default) but got None."),
        ({"pruner": {"name": "asha"}},
         "error: pruner.name must be one of {'none', 'median', 'percentile', 'threshold', 'successive_halving', "
         "'hyperband'} but got 'asha'."),
        # Optuna would refuse these inside trial 0, with a traceback; an int range would cut 1.5 to 1 unsaid.
        ({"search_space": {"model.lr": {"type": "float", "low": 0.001, "high": 0.1, "log": True, "step": 0.01}}},
         "error: search_space['model.lr'].step must be unset for a log range but got 0.01."),
        ({"search_space": {"model.lr": {"type": "float", "low": 0.001, "high": 0.1, "step": 0}}},
         "error: search_space['model.lr'].step must be a finite number > 0 but got 0."),
        ({"search_space": {"model.depth": {"type": "int", "low": 1.5, "high": 3}}},
         "error: search_space['model.depth'].low must be an integer but got 1.5."),
        ({"search_space": {"model.depth": {"type": "int", "low": 1, "high": 3, "choices": [1, 2]}}},
         "error: search_space['model.depth'] must be a mapping with keys among ['high', 'log', 'low', 'step', "
         "'type'] but got ['choices']."),
        ({"sampler": {"name": "random"}},
         "error: sampler.seed must be set (an integer, for a reproducible study) but got None."),
        ({"sampler": {"name": "tpe", "seed": 0, "multivariate": True, "constant_liar": True}},
         "error: sampler.n_startup_trials must be set explicitly for tpe (Optuna 5 changed its default) but got None."),
        ({"sampler": {"name": "tpe", "seed": 0, "multivariate": True, "n_startup_trials": 1}},
         "error: sampler.constant_liar must be set explicitly for tpe (Optuna 5 changed its default) but got None."),
        ({"objective": {"metric": "val/pref_acc", "tie_break_direction": "max"}},
         "error: objective.tie_break_direction must be one of {'maximize', 'minimize'} but got 'max'."),
        ({"storage": {"max_retry": -1}}, "error: storage.max_retry must be an integer >= 0 but got -1."),
        ({"storage": {"heartbeat_interval": 0, "grace_period": 5}},
         "error: storage.heartbeat_interval must be an integer >= 1 but got 0."),
        ({"overrides": {"model.depth": 3}},
         "error: overrides must be keys that are not also searched but got ['model.depth']."),
        ({"overrides": {"model.dpeth": 3}},
         "error: overrides key 'model.dpeth' must be a key of the base config but got 'model.dpeth'."),
        ({"study_name": "a/b"},  # the name is a file name in the journal's folder
         "error: study_name must be a name of letters, digits, '_', '.' or '-' but got 'a/b'."),
        ({"torch_threads": 0}, "error: torch_threads must be an integer >= 1 but got 0."),
    ],
)
@pytest.mark.usefixtures("in_tmp_path")  # cwd = tmp_path, no inherited MLflow URI
def test_bad_sweep_file_is_one_error_line_before_any_trial(tmp_path, capsys, changes, message):
    code = main(["--config", str(write_sweep(tmp_path, **changes))])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err == [message]
    assert not (tmp_path / "mlruns").exists()  # no study, no run


@pytest.mark.usefixtures("in_tmp_path")
def test_a_base_config_logging_elsewhere_than_mlflow_is_refused(tmp_path, capsys):
    path = write_sweep(tmp_path)
    csv = {"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": {"save_dir": "logs"}}
    (tmp_path / "base.yaml").write_text(yaml.safe_dump({**BASE, "trainer": {**BASE["trainer"], "logger": csv}}))
    assert main(["--config", str(path)]) == 2
    assert capsys.readouterr().err == (
        "error: trainer.logger must be ddt_lightning.tracking.MLFlowLogger in the base config (trials log to MLflow) "
        f"but got {csv!r}.\n")


@pytest.mark.usefixtures("in_tmp_path")
@pytest.mark.parametrize("top", ["0", "-1"])
def test_a_summary_of_fewer_than_one_trial_is_refused(tmp_path, capsys, top):
    assert main(["--config", str(write_sweep(tmp_path)), "--top", top]) == 2
    assert capsys.readouterr().err == f"error: --top must be an integer >= 1 but got {int(top)}.\n"
    assert not (tmp_path / "mlruns").exists()


@pytest.mark.usefixtures("in_tmp_path")  # cwd = tmp_path, no inherited MLflow URI
def test_unreachable_storage_is_one_error_line_with_the_password_hidden(tmp_path, capsys):
    from sweep_cartpole import write_sweep as write_cartpole_sweep  # a base config whose trials build

    url = "postgresql+psycopg://ddt:secret@127.0.0.1:1/nothing"
    code = main(["--config", str(write_cartpole_sweep(tmp_path, "unreachable", 2)), "--storage", url])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1
    assert err[0].startswith(
        "error: --storage must be a reachable database URL but got 'postgresql+psycopg://ddt:***@127.0.0.1:1/nothing'")
    assert "secret" not in err[0]
    assert not (tmp_path / "mlruns").exists()


@pytest.mark.usefixtures("in_tmp_path")  # cwd = tmp_path, no inherited MLflow URI
def test_sqlite_is_refused_for_parallel_workers(tmp_path, capsys):
    code = main(["--config", str(write_sweep(tmp_path)), "--storage", "sqlite:///optuna.db", "--workers", "2"])
    assert code == 2
    assert capsys.readouterr().err.strip() == (
        "error: --storage must be a journal file or a server database for --workers 2 but got 'sqlite:///optuna.db'.")


def test_command_line_values_replace_the_sweep_files(tmp_path):
    path = write_sweep(tmp_path, storage={"heartbeat_interval": 5, "grace_period": 20, "max_retry": 1},
                       mlflow={"experiment_name": "exp"})
    sweep = load_sweep_config(path, n_trials=7, storage="x.journal", study_name="other")
    assert (sweep.n_trials, sweep.storage.url, sweep.study_name) == (7, "x.journal", "other")
    # --storage replaces the URL alone: the file's heartbeat, grace and retry settings stay.
    assert sweep.storage == StorageSettings("x.journal", 5, 20, 1)
    assert sweep.experiment_name == "exp"
    assert load_sweep_config(write_sweep(tmp_path)).experiment_name == "unit"  # the study's name by default
    with pytest.raises(ConfigError) as error:
        load_sweep_config(path, timeout=0)
    assert str(error.value) == "--timeout must be a finite number > 0 but got 0."
    assert sweep.base_configs == ((tmp_path / "base.yaml").resolve(),)
    assert sweep.objective.metric == "val/pref_acc" and sweep.objective.direction == "maximize"
    assert sweep.objective.tie_break_metric == "val/loss"


def test_config_keys_step_into_init_args_like_the_cli():
    assert config_has_key(BASE, "model.depth")
    assert config_has_key(BASE, "data.num_train_pairs")  # the CLI's shorthand for data.init_args.num_train_pairs
    assert config_has_key(BASE, "data.init_args.num_train_pairs")
    assert not config_has_key(BASE, "data.num_val_pairs")
    assert not config_has_key(BASE, "model.depth.x")


def test_merge_configs_overrides_key_by_key():
    merged = merge_configs([{"model": {"depth": 2, "lr": 1.0}}, {"model": {"depth": 3}, "seed": 1}])
    assert merged == {"model": {"depth": 3, "lr": 1.0}, "seed": 1}


def test_override_args_keep_types_for_the_cli():
    assert override_args({"model.depth": 3, "model.learn_beta": True, "model.lr": 0.5, "x.name": "a",
                          "model.reward_range": [0.0, 2.0]}) == [
        "--model.depth=3", "--model.learn_beta=true", "--model.lr=0.5", "--x.name=a", "--model.reward_range=[0.0, 2.0]"]


def test_corner_values_give_each_key_its_ends_and_every_choice():
    from ddt_lightning.sweep.space import SearchParam, corner_values

    space = [SearchParam("i", "int", low=1, high=6, step=2), SearchParam("f", "float", low=0.1, high=0.5),
             SearchParam("c", "categorical", choices=("a", "b", "c"))]
    # Three settings for three choices; the int's highest value on its grid is 5, not 6.
    assert corner_values(space) == [{"i": 1, "f": 0.1, "c": "a"}, {"i": 5, "f": 0.5, "c": "b"},
                                    {"i": 1, "f": 0.1, "c": "c"}]
    # A stepped float's too: 0.1 to 0.5 by 0.15 is 0.1, 0.25, 0.4, and 0.4 is what a trial can sample.
    stepped = SearchParam("s", "float", low=0.1, high=0.5, step=0.15)
    assert [corner["s"] for corner in corner_values([stepped])] == [0.1, 0.4]
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    with pytest.warns(UserWarning):  # Optuna moves the range's top onto the grid, and says so
        study.optimize(lambda trial: stepped.suggest(trial), n_trials=30)
    assert max(trial.params["s"] for trial in study.trials) == pytest.approx(0.4)


def test_search_params_sample_inside_their_ranges():
    depth = parse_search_param("model.depth", {"type": "int", "low": 1, "high": 4})
    lr = parse_search_param("model.lr", {"type": "float", "low": 1e-4, "high": 1e-1, "log": True})
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(20):
        trial = study.ask()
        assert 1 <= depth.suggest(trial) <= 4
        assert 1e-4 <= lr.suggest(trial) <= 1e-1
    assert trial.distributions["model.lr"] == FloatDistribution(1e-4, 1e-1, log=True)
    assert trial.distributions["model.depth"] == IntDistribution(1, 4)


@pytest.mark.parametrize(
    ("objective", "pairs", "best_first"),
    [
        # Higher accuracy first; among equal accuracies the lower loss; a missing loss after any present one.
        (Objective("acc", "maximize", "loss", "minimize"),
         [(0.8, 0.1), (0.9, None), (0.9, 0.6), (0.9, 0.4)], [(0.9, 0.4), (0.9, 0.6), (0.9, None), (0.8, 0.1)]),
        # Both directions flipped: lower value first, then the higher tie-break; missing still last among ties.
        (Objective("loss", "minimize", "acc", "maximize"),
         [(0.5, 0.7), (0.3, None), (0.3, 0.2), (0.3, 0.9)], [(0.3, 0.9), (0.3, 0.2), (0.3, None), (0.5, 0.7)]),
        # A better value wins whatever the tie-breaks say.
        (Objective("acc", "maximize", "loss", "minimize"), [(0.7, 0.0), (0.71, None)], [(0.71, None), (0.7, 0.0)]),
    ],
)
def test_rank_key_orders_by_value_then_present_tie_break(objective, pairs, best_first):
    assert sorted(pairs, key=lambda pair: objective.rank_key(*pair)) == best_first


def test_best_epoch_breaks_ties_on_the_tie_break_metric(tmp_path):
    sweep = load_sweep_config(write_sweep(tmp_path))
    epochs = EpochMetrics(sweep.objective)
    epochs.history = [(0.8, 0.5), (0.9, None), (0.9, 0.6), (0.9, 0.4), (0.7, 0.1)]
    assert epochs.best() == (0.9, 0.4)
    # An epoch without the tie-break loses the tie to one that has it, whichever comes first.
    epochs.history = [(0.9, None), (0.9, 0.6)]
    assert epochs.best() == (0.9, 0.6)


def test_a_nan_epoch_ranks_last_wherever_it_falls(tmp_path):
    # val/pref_acc is NaN when every pair ties: it must neither win by coming first nor hide a NaN best.
    import math

    sweep = load_sweep_config(write_sweep(tmp_path))
    epochs = EpochMetrics(sweep.objective)
    for history in ([(math.nan, 0.3), (0.8, 0.2)], [(0.8, 0.2), (math.nan, 0.3)]):
        epochs.history = history
        assert epochs.best() == (0.8, 0.2)
    # A NaN tie-break is a missing one: the epoch with a real tie-break wins the tie.
    epochs.history = [(0.7, math.nan), (0.7, 0.1)]
    assert epochs.best() == (0.7, 0.1)


def _add_trials(study: optuna.Study, rows: list[tuple[TrialState, float | None, float | None]]) -> None:
    distribution = {"model.depth": IntDistribution(1, 3)}
    for number, (state, value, tie) in enumerate(rows):
        study.add_trial(optuna.create_trial(state=state, value=value, params={"model.depth": 1 + number % 3},
                                            distributions=distribution,
                                            user_attrs={} if tie is None else {TIE_BREAK_ATTR: tie}))


def test_trials_rank_by_value_then_tie_break_then_number(tmp_path):
    sweep = load_sweep_config(write_sweep(tmp_path))
    study = optuna.create_study(direction="maximize")
    complete, pruned, failed = TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL
    _add_trials(study, [(complete, 0.9, 0.5), (complete, 0.95, 0.7), (complete, 0.95, 0.3), (pruned, None, None),
                        (complete, 0.95, None), (failed, None, None), (complete, 0.95, 0.3)])
    # 0.95 with loss 0.3 (trials 2 and 6, the earlier first), 0.7, then no loss; 0.9; the unranked by number.
    assert [t.number for t in rank_trials(study.get_trials(), sweep.objective)] == [2, 6, 1, 4, 0, 3, 5]


def test_trials_are_counted_in_every_state():
    study = optuna.create_study(direction="maximize")
    complete, pruned, failed = TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL
    _add_trials(study, [(complete, 0.9, None), (pruned, None, None), (complete, 0.8, None), (failed, None, None)])
    study.enqueue_trial({"model.depth": 2})  # a WAITING trial, not yet asked
    study.ask()  # ... which this ask turns RUNNING
    study.enqueue_trial({"model.depth": 3})
    counts = count_trials(study.get_trials())
    assert counts.by_state == {TrialState.COMPLETE: 2, TrialState.PRUNED: 1, TrialState.FAIL: 1,
                               TrialState.RUNNING: 1, TrialState.WAITING: 1}
    assert (counts.finished, counts.asked) == (3, 5)
    assert counts.tally() == "2 COMPLETE, 1 FAIL, 1 PRUNED, 1 RUNNING, 1 WAITING"


@pytest.mark.parametrize(
    ("keys", "labels"),
    [
        (["model.reward_net.init_args.weight_decay", "model.lr"], ["weight_decay", "lr"]),
        # Two keys ending alike grow a part each until they differ; init_args is no part of a label.
        (["model.reward_net.init_args.weight_decay", "model.weight_decay", "model.lr"],
         ["reward_net.weight_decay", "model.weight_decay", "lr"]),
        # Where the parts run out, the whole key.
        (["x.init_args.y", "x.y"], ["x.init_args.y", "x.y"]),
        (["b", "a.b", "c.a.b"], ["b", "a.b", "c.a.b"]),
        (["model.init_args.lr", "data.init_args.lr"], ["model.lr", "data.lr"]),
    ],
)
def test_short_names_are_the_shortest_unique_suffixes(keys, labels):
    assert short_names(keys) == dict(zip(keys, labels))


def test_a_finished_trial_is_one_line_with_its_short_params_and_seconds(tmp_path):
    space = {"model.depth": {"type": "int", "low": 1, "high": 3},
             "model.lr": {"type": "float", "low": 1e-4, "high": 1e-1, "log": True}}
    sweep = load_sweep_config(write_sweep(tmp_path, search_space=space))
    study = optuna.create_study(direction="maximize")
    distributions = {"model.depth": IntDistribution(1, 3), "model.lr": FloatDistribution(1e-4, 1e-1, log=True)}
    for state, value, params, seconds in [(TrialState.COMPLETE, 0.925, {"model.depth": 2, "model.lr": 0.0012346}, 4.26),
                                          (TrialState.PRUNED, None, {"model.depth": 1}, 1.0)]:
        trial = optuna.create_trial(state=state, value=value, params=params,
                                    distributions={key: distributions[key] for key in params})
        trial.datetime_complete = trial.datetime_start + datetime.timedelta(seconds=seconds)
        study.add_trial(trial)
    complete, pruned = study.get_trials()
    assert trial_line(complete, sweep) == "trial 0 COMPLETE val/pref_acc=0.9250 depth=2 lr=0.001235 4.3s"
    # A param the trial never drew is left out of its line.
    assert trial_line(pruned, sweep) == "trial 1 PRUNED val/pref_acc=- depth=1 1.0s"


def test_journal_trial_with_a_stale_heartbeat_is_failed_and_retried_with_its_params(tmp_path):
    settings = StorageSettings(url=str(tmp_path / "study.journal"), heartbeat_interval=1, grace_period=30)
    storage = open_storage(settings, "stale")
    study = optuna.create_study(storage=storage, study_name="stale")
    alive, dead = study.ask(), study.ask()
    for trial in (alive, dead):
        trial.suggest_int("model.depth", 1, 3)
    # The dead trial's last beat 100 s ago, well past the grace period; the live one's now. No sleep: a loaded
    # machine that stalls the test for a while must not make the live beat stale too.
    storage.set_trial_system_attr(trial_id(storage, "stale", dead.number), JOURNAL_HEARTBEAT_ATTR, time.time() - 100)
    record_heartbeat(storage, trial_id(storage, "stale", alive.number))
    seen = []
    assert fail_stale_trials(study, storage, settings, on_failed=lambda t: seen.append(t.number)) == [dead.number]
    assert seen == [dead.number]
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.RUNNING, TrialState.FAIL, TrialState.WAITING]
    assert trials[2].params == trials[1].params
    assert trials[2].system_attrs["failed_trial"] == dead.number


def test_a_stale_check_fails_only_running_trials_that_beat_once_and_retries_at_most_max_retry_times(tmp_path):
    settings = StorageSettings(url=str(tmp_path / "study.journal"), heartbeat_interval=1, grace_period=30,
                               max_retry=0)
    storage = open_storage(settings, "stale")
    study = optuna.create_study(storage=storage, study_name="stale")
    earlier = study.ask()
    study.tell(earlier, state=TrialState.FAIL)  # failed before: not this check's to report again
    study.ask()  # this one has not beaten yet: its worker is still starting
    dead = study.ask()
    storage.set_trial_system_attr(trial_id(storage, "stale", dead.number), JOURNAL_HEARTBEAT_ATTR, time.time() - 100)
    seen = []
    assert fail_stale_trials(study, storage, settings, on_failed=lambda t: seen.append(t.number)) == [dead.number]
    assert seen == [dead.number]
    # max_retry 0: the dead trial is failed and not retried.
    assert [t.state for t in study.get_trials()] == [TrialState.FAIL, TrialState.RUNNING, TrialState.FAIL]


def test_a_heartbeat_block_beats_while_it_runs(tmp_path):
    from ddt_lightning.sweep.storage import heartbeat

    from test_sweep_runs import wait_for_running_trial

    storage = open_storage(StorageSettings(url=str(tmp_path / "study.journal")), "beat")
    study = optuna.create_study(storage=storage, study_name="beat")
    number = trial_id(storage, "beat", study.ask().number)
    with heartbeat(storage, number, 0.01):
        wait_for_running_trial(study, lambda trial: JOURNAL_HEARTBEAT_ATTR in trial.system_attrs, 30, 0.01)
    assert JOURNAL_HEARTBEAT_ATTR in storage.get_trial(number).system_attrs


def test_an_sqlite_storage_is_locked_beside_its_database_file(tmp_path, monkeypatch):
    from ddt_lightning.sweep.storage import storage_lock

    monkeypatch.chdir(tmp_path / "..")  # not the database's folder: a relative lock path would land here
    with storage_lock(f"sqlite:///{tmp_path}/optuna.db", "study"):
        assert (tmp_path / "optuna.lock").exists()


@pytest.mark.usefixtures("in_tmp_path")  # the base config's store, sqlite:///mlruns/mlflow.db, lands in tmp_path
def test_a_rerun_marks_an_ended_parent_run_running_again(tmp_path):
    from mlflow.tracking import MlflowClient

    from ddt_lightning.sweep.runs import reopen_parent_run

    sweep = load_sweep_config(write_sweep(tmp_path))
    tracking = MlflowClient(sweep.tracking_uri)
    run_id = tracking.create_run(tracking.create_experiment("unit")).info.run_id
    tracking.set_terminated(run_id, "FAILED")
    reopen_parent_run(sweep, run_id)
    assert tracking.get_run(run_id).info.status == "RUNNING"
    reopen_parent_run(sweep, run_id)  # already running: stays so
    assert tracking.get_run(run_id).info.status == "RUNNING"


def test_the_study_figures_of_several_objectives_plot_the_first(monkeypatch):
    from ddt_lightning.sweep import runs

    targets = []
    monkeypatch.setattr(runs, "study_figures", lambda study, metric, target: targets.append(target) or {})
    assert runs._log_study_figures(None, "run", None, "val/pref_acc", several=True) == []
    trial = optuna.trial.create_trial(values=[0.9, 5.0], distributions={}, params={})
    assert targets[0](trial) == 0.9
    runs._log_study_figures(None, "run", None, "val/pref_acc")
    assert targets[1] is None  # one objective: Optuna's own target, the trial's value


def test_the_sanity_check_epochs_values_never_score_a_trial(tmp_path):
    from types import SimpleNamespace

    epochs = EpochMetrics(load_sweep_config(write_sweep(tmp_path)).objective)
    metrics = {"val/pref_acc": torch.tensor(0.9), "val/loss": torch.tensor(0.3)}
    epochs.on_validation_end(SimpleNamespace(sanity_checking=True, callback_metrics=metrics), None)
    assert epochs.history == []
    epochs.on_validation_end(SimpleNamespace(sanity_checking=False, callback_metrics=metrics), None)
    assert epochs.history == [pytest.approx((0.9, 0.3))]



@pytest.mark.parametrize(
    ("location", "absolute"),
    [("mlruns/optuna/s.journal", "{cwd}/mlruns/optuna/s.journal"), ("sqlite:///optuna.db", "sqlite:///{cwd}/optuna.db"),
     ("sqlite:////data/optuna.db", "sqlite:////data/optuna.db"), ("sqlite:///:memory:", "sqlite:///:memory:"),
     ("postgresql+psycopg://u@h/db", "postgresql+psycopg://u@h/db")],
)
def test_relative_storage_files_are_made_absolute(tmp_path, monkeypatch, location, absolute):
    monkeypatch.chdir(tmp_path)
    assert absolute_location(location) == absolute.format(cwd=tmp_path)


def test_heartbeats_reach_the_journal_while_a_trial_reads_configs_elsewhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    storage = open_storage(StorageSettings(url="study.journal"), "cd")
    study = optuna.create_study(storage=storage, study_name="cd")
    trial = study.ask()
    elsewhere = tmp_path / "configs"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # as the CLI's config parser does while it reads a config file in another folder
    size = (tmp_path / "study.journal").stat().st_size
    record_heartbeat(storage, trial_id(storage, "cd", trial.number))
    assert (tmp_path / "study.journal").stat().st_size > size
    assert list(elsewhere.iterdir()) == []


@pytest.mark.usefixtures("in_tmp_path")
def test_workers_on_one_study_draw_distinct_reproducible_params(tmp_path):
    space = {"model.depth": {"type": "int", "low": 1, "high": 1000},
             "model.lr": {"type": "float", "low": 1e-4, "high": 1e-1, "log": True}}
    sweep = load_sweep_config(write_sweep(tmp_path, search_space=space, n_trials=3,
                                          storage={"url": str(tmp_path / "unit.journal")}))

    def worker_study() -> Session:
        # Each worker process builds its own sampler from the same sweep file (same seed).
        storage = open_storage(sweep.storage, "unit")
        study = optuna.create_study(storage=storage, study_name="unit", sampler=sweep.make_sampler(),
                                    load_if_exists=True)
        return Session(sweep, study, storage, "no-parent")

    def draw(sessions: list[Session]) -> list[dict]:
        drawn = []
        for session in sessions:
            trial, _ = _next_trial(session)
            drawn.append({param.key: param.suggest(trial) for param in sweep.space})
        return drawn

    first, second = worker_study(), worker_study()
    drawn = draw([first, second, first])
    assert drawn[0] != drawn[1] != drawn[2] != drawn[0]
    # The same asks in a fresh study, from one worker, draw the same params: the study stays reproducible.
    (tmp_path / "unit.journal").unlink()
    again = worker_study()
    assert draw([again, again, again]) == drawn


def test_the_shipped_cartpole_sweep_file_is_valid():
    # Loading checks every searched key against the base config, whatever the keys are named.
    sweep = load_sweep_config(REPO / "sweeps/cartpole.yaml")
    assert sweep.base_configs == ((REPO / "configs/cartpole.yaml").resolve(),)
    assert len(sweep.space) == 6
    assert sweep.n_trials == 20 and sweep.objective.metric == "val/pref_acc"
    assert isinstance(sweep.make_sampler(), optuna.samplers.TPESampler)
    assert isinstance(sweep.make_pruner(), optuna.pruners.MedianPruner)


def test_the_shipped_mnist_sweep_file_is_valid():
    sweep = load_sweep_config(REPO / "sweeps/mnist.yaml")
    assert sweep.base_configs == ((REPO / "configs/mnist.yaml").resolve(),)
    assert "num_classes" in short_names([p.key for p in sweep.space]).values()


def _table_rows(table: str) -> list[list[str]]:
    """The summary table's data rows (after the header and its dashes), split into cells."""
    lines = table.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("---")) + 1
    return [line.split() for line in lines[start:]]


def test_a_summary_of_the_top_two_starts_at_the_best_trial(tmp_path):
    sweep = load_sweep_config(write_sweep(tmp_path))
    study = optuna.create_study(direction="maximize")
    complete = TrialState.COMPLETE
    _add_trials(study, [(complete, 0.7, 0.3), (complete, 0.9, 0.2), (complete, 0.8, 0.1)])
    rows = _table_rows(summary_table(Session(sweep, study, None, "p"), top=2))
    # trial, state, value, tie-break, model.depth (1 + number % 3)
    assert rows == [["1", "COMPLETE", "0.9000", "0.2000", "2"], ["2", "COMPLETE", "0.8000", "0.1000", "3"]]


def test_a_multi_objective_summary_puts_the_front_first_with_each_trials_epic(tmp_path):
    objectives = [{"metric": "val/pref_acc", "direction": "maximize"},
                  {"metric": "effective_nodes", "direction": "minimize"}]
    sweep = load_sweep_config(write_sweep(tmp_path, objectives=objectives))
    study = optuna.create_study(directions=["maximize", "minimize"])
    distribution = {"model.depth": IntDistribution(1, 3)}
    # Trial 1 is dominated by trial 2 (more accurate with fewer nodes); trials 0 and 2 make the front.
    for number, (values, epic) in enumerate([((0.95, 7.0), 0.1), ((0.80, 5.0), 0.3), ((0.90, 3.0), 0.2)]):
        study.add_trial(optuna.create_trial(values=list(values), params={"model.depth": 1 + number},
                                            distributions=distribution, user_attrs={EPIC_ATTR: epic}))
    table = summary_table(Session(sweep, study, None, "p"), top=2)
    assert table.splitlines()[1] == "Pareto front: 2 trials (0, 2)"
    # trial, state, front, accuracy, nodes, EPIC, model.depth: the front first, by accuracy.
    assert _table_rows(table) == [["0", "COMPLETE", "*", "0.95", "7", "0.1", "1"],
                                  ["2", "COMPLETE", "*", "0.9", "3", "0.2", "3"]]


def test_a_grace_period_equal_to_the_heartbeat_interval_is_refused():
    from ddt_lightning.checks import ConfigError
    from ddt_lightning.sweep.config import parse_storage

    with pytest.raises(ConfigError, match=r"^storage.grace_period must be an integer > heartbeat_interval \(10\) "
                                          r"but got 10.$"):
        parse_storage({"heartbeat_interval": 10, "grace_period": 10})
    assert parse_storage({"heartbeat_interval": 10, "grace_period": 11}).grace_period == 11
