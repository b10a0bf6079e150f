"""End-to-end sweeps of a tiny CartPole config: MLflow parent/child runs, pruning, resume, workers, dead workers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import optuna
import pytest
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState
from conftest import free_port
from sweep_cartpole import write_sweep

from ddt_lightning.sweep import command
from ddt_lightning.sweep.command import main
from ddt_lightning.sweep.config import StorageSettings
from ddt_lightning.sweep.storage import open_storage

pytestmark = pytest.mark.slow
REPO = Path(__file__).resolve().parents[1]
FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)


@pytest.fixture
def folder(in_tmp_path, monkeypatch):
    """A fresh working folder (see conftest); spawned workers import this checkout."""
    monkeypatch.setenv("PYTHONPATH", f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return in_tmp_path


def study_storage(folder: Path, study: str, url: str | None = None):
    """The storage of ``study``: the database at ``url``, else its journal file in ``folder``."""
    return open_storage(StorageSettings(url=url or str(folder / "mlruns/optuna" / f"{study}.journal")), study)


def load_study(folder: Path, study: str, url: str | None = None) -> optuna.Study:
    return optuna.load_study(study_name=study, storage=study_storage(folder, study, url))


def running_trials(folder: Path, study: str, url: str | None = None) -> list:
    """The study's RUNNING trials, read through a storage whose connections are closed again at once: a poll every
    0.2 s would otherwise hold one more PostgreSQL connection each time, past its 100 clients on a slow machine."""
    storage = study_storage(folder, study, url)
    try:
        return optuna.load_study(study_name=study, storage=storage).get_trials(states=(TrialState.RUNNING,))
    finally:
        if isinstance(storage, optuna.storages.RDBStorage):
            storage.engine.dispose()


def wait_for_running_trial(study: optuna.Study, matches, seconds: float, poll: float) -> None:
    """Return once a RUNNING trial of ``study`` satisfies ``matches`` (or ``seconds`` have passed)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not any(matches(t) for t in study.get_trials(states=(TrialState.RUNNING,))):
        time.sleep(poll)


def sweep_runs(folder: Path, study: str) -> tuple[MlflowClient, list, list]:
    """The MLflow client, the parent runs and the child runs of a study's experiment."""
    client = MlflowClient(f"sqlite:///{folder}/mlruns/mlflow.db")
    experiment = client.get_experiment_by_name(f"{study}-sweep")
    runs = client.search_runs([experiment.experiment_id])
    parents = [r for r in runs if r.data.tags.get("ddt_sweep.role") == "parent"]
    children = [r for r in runs if r.data.tags.get("ddt_sweep.role") == "trial"]
    return client, parents, children


def postgres_url() -> str:
    """The test database from ``.ci/run``; required in CI, else the test is skipped."""
    url = os.environ.get("DDT_TEST_POSTGRES_URL")
    if not url:
        if os.environ.get("CI") == "true":
            pytest.fail("DDT_TEST_POSTGRES_URL must be set in CI (.ci/run starts PostgreSQL and exports it).")
        pytest.skip("DDT_TEST_POSTGRES_URL is unset: start PostgreSQL and export its URL to run this test.")
    return url


def test_four_trials_make_one_parent_and_four_children_with_params_metrics_and_figures(folder, capsys):
    assert main(["--config", str(write_sweep(folder, "four", 4))]) == 0
    study = load_study(folder, "four")
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 4
    client, parents, children = sweep_runs(folder, "four")
    assert len(parents) == 1 and len(children) == 4
    parent = parents[0]
    by_number = {int(r.data.tags["optuna.trial_number"]): r for r in children}
    for trial in trials:
        run = by_number[trial.number]
        assert run.info.run_id == trial.user_attrs["mlflow_run_id"]
        assert run.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert run.data.tags["optuna.trial_state"] == "COMPLETE" and run.info.status == "FINISHED"
        # The sampled values reached the fit: the model's own hparams equal the trial's params.
        assert float(run.data.params["lr"]) == pytest.approx(trial.params["model.lr"])
        assert float(run.data.params["weight_decay"]) == pytest.approx(trial.params["model.weight_decay"])
        assert float(run.data.params["balance_penalty"]) == trial.params["model.balance_penalty"]
        assert float(run.data.params["sweep.model.lr"]) == pytest.approx(trial.params["model.lr"])
        history = [m.value for m in client.get_metric_history(run.info.run_id, "val/pref_acc")]
        assert len(history) == 2  # one per epoch
        assert trial.value == pytest.approx(max(history))  # a trial scores its best epoch
        assert run.data.metrics["sweep/objective"] == pytest.approx(trial.value)  # the compare view's score
        artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert "config.yaml" in artifacts and any(p.startswith("best-epoch=") for p in artifacts)
    # Every child has the same param and metric names, so MLflow's compare view lines them up.
    assert len({tuple(sorted(r.data.params)) for r in children}) == 1
    assert len({tuple(sorted(r.data.metrics)) for r in children}) == 1
    figures = {a.path for a in client.list_artifacts(parent.info.run_id, "figures")}
    assert figures == {f"figures/{name}.png" for name in
                       ("optimization_history", "param_importances", "parallel_coordinate", "slice")}
    best_value = max(t.value for t in trials)
    best = min((t for t in trials if t.value == best_value), key=lambda t: (t.user_attrs["tie_break_value"], t.number))
    assert parent.data.tags["best_run_id"] == best.user_attrs["mlflow_run_id"]
    assert json.loads(parent.data.tags["best_params"]) == best.params
    assert parent.data.metrics["best_value"] == pytest.approx(best_value)
    out = capsys.readouterr().out.splitlines()
    # One line per trial as it finished, then the summary table.
    assert sorted(line.split()[1] for line in out[:4]) == ["0", "1", "2", "3"]
    assert all(line.startswith("trial ") and " COMPLETE val/pref_acc=" in line for line in out[:4])
    assert out[4] == f"study 'four': 4 COMPLETE; parent run {parent.info.run_id}"
    assert out[7].split()[0] == str(best.number)  # best trial first
    # The table's header names the searched params by their short names, as the trial lines do.
    searched = [line.split("=")[0].split()[-1] for line in out[0].split()[4:-1]]
    assert out[5].split() == ["trial", "state", "val/pref_acc", "val/loss", *searched, "run_id"]


def test_aggressive_pruner_marks_trials_pruned_in_optuna_and_mlflow(folder):
    # No val/pref_acc reaches 1.01, so every trial is pruned at its first epoch.
    pruner = {"name": "threshold", "lower": 1.01, "n_warmup_steps": 0}
    assert main(["--config", str(write_sweep(folder, "pruned", 2, pruner=pruner, max_epochs=3))]) == 0
    trials = load_study(folder, "pruned").get_trials()
    assert [t.state for t in trials] == [TrialState.PRUNED] * 2
    assert [sorted(t.intermediate_values) for t in trials] == [[0], [0]]
    client, parents, children = sweep_runs(folder, "pruned")
    assert len(children) == 2
    for run in children:
        assert run.data.tags["optuna.trial_state"] == "PRUNED"
        assert run.info.status == "KILLED"
        assert len(client.get_metric_history(run.info.run_id, "val/pref_acc")) == 1


def test_rerunning_resumes_the_study_with_one_parent(folder):
    sweep = str(write_sweep(folder, "resume", 3))
    assert main(["--config", sweep]) == 0
    first = [(t.number, t.datetime_start) for t in load_study(folder, "resume").get_trials()]
    assert main(["--config", sweep, "--n-trials", "5"]) == 0
    trials = load_study(folder, "resume").get_trials()
    assert [t.number for t in trials] == [0, 1, 2, 3, 4]
    assert all(t.state == TrialState.COMPLETE for t in trials)
    assert [(t.number, t.datetime_start) for t in trials[:3]] == first  # not rerun
    _, parents, children = sweep_runs(folder, "resume")
    assert len(parents) == 1 and len(children) == 5


def test_a_tracking_server_that_is_down_stops_the_sweep_naming_how_a_sweep_file_sets_the_store(folder, capsys,
                                                                                                monkeypatch):
    uri = f"http://127.0.0.1:{free_port()}"  # a port nothing listens on
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    assert main(["--config", str(write_sweep(folder, "down", 2))]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: tracking_uri must be a reachable MLflow tracking server but got '{uri}' (")
    assert err.endswith("; start the server or name another store (the sweep file's overrides: "
                        "trainer.logger.init_args.tracking_uri, or MLFLOW_TRACKING_URI).\n")
    assert len(err.splitlines()) == 1 and not (folder / "mlruns" / "optuna").exists()


def test_a_value_the_fit_refuses_at_a_corner_of_the_space_stops_the_sweep_before_any_trial(folder, capsys):
    beta = {"model.reward_net.init_args.beta": {"type": "float", "low": -2.0, "high": 1.0}}
    assert main(["--config", str(write_sweep(folder, "corner", 2, space=beta))]) == 2
    assert capsys.readouterr().err == (
        "error: search_space must be settings the fit accepts but got {'model.reward_net.init_args.beta': -2.0} "
        "(beta must be a finite number > 0 but got -2.0).\n")
    assert not (folder / "mlruns").exists()  # no study, no run


def test_a_failing_trial_ends_its_run_and_the_parent_failed_and_a_rerun_reopens_the_parent(folder, capsys,
                                                                                          monkeypatch):
    from ddt_lightning.checks import ConfigError
    from ddt_lightning.sweep.objective import EpochMetrics

    def fails(self):
        raise ConfigError("objective.metric must be a metric the fit logs every validation epoch but got 'x'.")

    sweep = write_sweep(folder, "fails", 2)
    with monkeypatch.context() as patch:
        patch.setattr(EpochMetrics, "best", fails)
        assert main(["--config", str(sweep)]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("error: objective.metric must be")
    client, (parent,), (child,) = sweep_runs(folder, "fails")
    assert (parent.info.status, child.info.status, child.data.tags["optuna.trial_state"]) == ("FAILED", "FAILED",
                                                                                            "FAIL")
    assert main(["--config", str(sweep)]) == 0
    _, parents, children = sweep_runs(folder, "fails")
    assert [p.info.run_id for p in parents] == [parent.info.run_id]  # the same parent, reopened and finished
    assert parents[0].info.status == "FINISHED" and sorted(c.info.status for c in children) == [
        "FAILED", "FINISHED", "FINISHED"]


def test_a_timeout_says_the_sweep_stopped_short_and_leaves_the_parent_running(folder, capsys):
    assert main(["--config", str(write_sweep(folder, "short", 3)), "--timeout", "0.05"]) == 0
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "stopped by --timeout after 1 of 3 trials; the parent run stays RUNNING, and rerunning the same command runs "
        "the rest")
    _, (parent,), children = sweep_runs(folder, "short")
    assert parent.info.status == "RUNNING" and len(children) == 1


def test_ctrl_c_in_a_trial_ends_its_run_and_the_parent_killed_and_exits_130(folder, capsys, monkeypatch):
    import signal

    from ddt_lightning.module import DDTRewardModel

    original = DDTRewardModel.training_step

    def training_step(self, *args, **kwargs):
        if self.global_step == 1:
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C, as the terminal sends it
        return original(self, *args, **kwargs)

    monkeypatch.setattr(DDTRewardModel, "training_step", training_step)
    # Python's own handler, as in a fresh process (an earlier test here may have left SIGINT ignored); Lightning
    # ignores SIGINT once interrupted, so it is put back after.
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        assert main(["--config", str(write_sweep(folder, "stopped", 2))]) == 130
    finally:
        signal.signal(signal.SIGINT, before)
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "interrupted: the running trials' runs and the parent run are KILLED; rerun the same command to go on "
        "(study 'stopped' keeps every finished trial)")
    _, (parent,), (child,) = sweep_runs(folder, "stopped")
    assert (parent.info.status, child.info.status) == ("KILLED", "KILLED")
    assert [t.state for t in load_study(folder, "stopped").get_trials()] == [TrialState.FAIL]


def test_resuming_with_another_range_for_a_searched_key_is_one_line(folder, capsys):
    from sweep_cartpole import SPACE

    assert main(["--config", str(write_sweep(folder, "changed", 1))]) == 0
    wider = {**SPACE, "model.lr": {"type": "float", "low": 1e-3, "high": 0.5, "log": True}}
    assert main(["--config", str(write_sweep(folder, "changed", 2, space=wider))]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "error: search_space['model.lr'] must be what study 'changed' searched, FloatDistribution(high=0.1, "
        "log=True, low=0.001, step=None) (or name a new study with --study-name) but got FloatDistribution(high=0.5, "
        "log=True, low=0.001, step=None).")
    assert len(load_study(folder, "changed").get_trials()) == 1


def _check_two_workers(folder: Path, study_name: str, url: str | None, max_epochs: int, monkeypatch) -> None:
    from ddt_lightning.sweep import worker

    storage = ["--storage", url] if url else []
    sweep = write_sweep(folder, study_name, 4, max_epochs=max_epochs)
    launcher, real_run_trial, waited = os.getpid(), worker.run_trial, []

    def run_trial(trial, sweep, parent_run_id):
        # The launcher's first trial starts once the other worker runs one too, however slowly it started (a
        # spawned worker imports everything first): then both have run trials whatever the machine's speed.
        if os.getpid() == launcher and not waited:
            waited.append(True)
            wait_for_running_trial(load_study(folder, study_name, url),
                                   lambda t: not t.user_attrs.get("worker", "").endswith(f":{launcher}"), 180, 0.5)
        return real_run_trial(trial, sweep, parent_run_id)

    monkeypatch.setattr(worker, "run_trial", run_trial)
    assert main(["--config", str(sweep), "--workers", "2", *storage]) == 0
    trials = load_study(folder, study_name, url).get_trials()
    assert len(trials) == 4
    assert sorted(t.number for t in trials) == [0, 1, 2, 3]
    assert all(t.state in FINISHED for t in trials)
    assert len({t.user_attrs["worker"] for t in trials}) == 2  # both workers ran trials
    # Both workers seed their samplers from the same sweep file, yet no two trials drew the same params.
    assert len({tuple(sorted(t.params.items())) for t in trials}) == 4
    _, parents, children = sweep_runs(folder, study_name)
    assert len(parents) == 1
    assert sorted(int(r.data.tags["optuna.trial_number"]) for r in children) == [0, 1, 2, 3]


@pytest.mark.parametrize("start_method", ["fork", "spawn"])
def test_two_workers_on_one_journal_file_share_the_study(folder, monkeypatch, start_method):
    monkeypatch.setattr(command, "START_METHOD", start_method)
    _check_two_workers(folder, f"journal2-{start_method}", None, 30, monkeypatch)


def test_two_workers_on_postgresql_share_the_study(folder, monkeypatch):
    _check_two_workers(folder, f"pg2-{uuid.uuid4().hex[:8]}", postgres_url(), 30, monkeypatch)


def _open_storage_at(url: str, ready, start, results) -> None:
    ready.put(True)  # imports done: only opening the storage is left
    start.wait()
    try:
        open_storage(StorageSettings(url=url), "race")
        results.put("ok")
    except Exception as error:  # noqa: BLE001 - the test reports what each process met
        results.put(f"{type(error).__name__}: {error}")


def test_workers_opening_a_new_postgresql_database_together_all_get_the_storage():
    import multiprocessing

    from sqlalchemy import create_engine, inspect, make_url, text

    base = postgres_url()
    context = multiprocessing.get_context("spawn")  # no forked copy of this process's connections
    for _ in range(2):
        # A new, empty schema first on the search path stands in for a new database (the test role owns the
        # test database, so it may make schemas; it need not be able to make databases).
        schema = f"race_{uuid.uuid4().hex[:8]}"
        engine = create_engine(base)
        with engine.begin() as connection:
            connection.execute(text(f"CREATE SCHEMA {schema}"))
        url = make_url(base).update_query_dict({"options": f"-csearch_path={schema}"}).render_as_string(
            hide_password=False)
        ready, start, results = context.Queue(), context.Event(), context.Queue()
        workers = [context.Process(target=_open_storage_at, args=(url, ready, start, results)) for _ in range(3)]
        try:
            for worker in workers:
                worker.start()
            for _ in workers:
                ready.get(timeout=120)
            start.set()  # all at once
            outcomes = sorted(results.get(timeout=120) for _ in workers)
            assert outcomes == ["ok"] * 3
            assert "trials" in inspect(engine).get_table_names(schema=schema)
        finally:
            for worker in workers:
                worker.join(timeout=60)
                if worker.is_alive():
                    worker.terminate()
            with engine.begin() as connection:
                connection.execute(text(f"DROP SCHEMA {schema} CASCADE"))
            engine.dispose()


def _worker(sweep: Path, url: str | None) -> subprocess.Popen:
    storage = ["--storage", url] if url else []
    return subprocess.Popen([sys.executable, "-m", "ddt_lightning", "sweep", "--config", str(sweep), "--no-summary",
                             *storage], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _check_killed_worker(folder: Path, study_name: str, url: str | None) -> None:
    n_trials = 3
    # Trials long enough (25 short epochs) that the victim is still inside its trial when it is killed. A grace
    # period of 10 s (beats every second) so that a live worker starved of CPU a while is not taken for dead.
    sweep = write_sweep(folder, study_name, n_trials, max_epochs=25, grace_period=10)
    victim, survivor = _worker(sweep, url), _worker(sweep, url)
    deadline = time.monotonic() + 120
    killed = None
    while killed is None and time.monotonic() < deadline:
        time.sleep(0.2)
        try:
            running = running_trials(folder, study_name, url)
        except KeyError:  # the study is not created yet
            continue
        # Kill once the victim's trial has its MLflow run, i.e. its fit is under way.
        mine = [t for t in running if t.user_attrs.get("worker", "").endswith(f":{victim.pid}")
                and "mlflow_run_id" in t.user_attrs]
        if mine:
            victim.kill()
            killed = mine[0].number
    assert killed is not None, "the victim worker never started a trial"
    victim.wait()
    assert survivor.wait(timeout=300) == 0
    trials = load_study(folder, study_name, url).get_trials()
    failed = [t for t in trials if t.state == TrialState.FAIL]
    assert [t.number for t in failed] == [killed], [(t.number, t.state, t.user_attrs, t.system_attrs) for t in trials]
    retries = [t for t in trials if t.system_attrs.get("failed_trial") == killed]
    assert len(retries) == 1 and retries[0].state in FINISHED
    assert retries[0].params == failed[0].params
    assert sum(t.state in FINISHED for t in trials) == n_trials
    assert not [t for t in trials if t.state == TrialState.RUNNING]
    client, parents, _ = sweep_runs(folder, study_name)
    assert len(parents) == 1  # the two workers started together, without a launcher, and made one parent
    killed_run = client.get_run(failed[0].user_attrs["mlflow_run_id"])
    assert killed_run.info.status == "FAILED" and killed_run.data.tags["optuna.trial_state"] == "FAIL"


def test_a_killed_workers_trial_is_failed_and_retried_on_journal(folder):
    _check_killed_worker(folder, "killed", None)


def test_a_killed_workers_trial_is_failed_and_retried_on_postgresql(folder):
    _check_killed_worker(folder, f"pgkill-{uuid.uuid4().hex[:8]}", postgres_url())


def test_a_failing_trial_stops_the_other_workers_trial_as_ctrl_c_would_not_left_running(folder, monkeypatch):
    from ddt_lightning.sweep import worker

    monkeypatch.setattr(command, "START_METHOD", "fork")  # the forked worker keeps the stand-in below
    launcher = os.getpid()

    def run_trial(trial, sweep, parent_run_id):
        if os.getpid() == launcher:
            # Fail only once the other worker is inside a trial of its own (it marks the trial on entering it).
            wait_for_running_trial(load_study(folder, "broken"), lambda t: t.user_attrs.get("entered"), 120, 0.2)
            raise RuntimeError("the launcher's trial broke")
        trial.set_user_attr("entered", True)
        time.sleep(120)  # still running when the launcher's trial fails

    monkeypatch.setattr(worker, "run_trial", run_trial)
    started = time.monotonic()
    with pytest.raises(RuntimeError, match="the launcher's trial broke"):
        main(["--config", str(write_sweep(folder, "broken", 4)), "--workers", "2"])
    assert time.monotonic() - started < 60  # the worker was stopped, not waited for
    # SIGTERM used to kill the worker mid-trial: its trial stayed RUNNING, blocking a rerun until its grace period.
    assert sorted(t.state.name for t in load_study(folder, "broken").get_trials()) == ["FAIL", "FAIL"]
