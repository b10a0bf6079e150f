"""The console of fit and sweep: Lightning's banners dropped, and only the known library warnings ignored."""

from __future__ import annotations

import logging
import tomllib
import warnings
from pathlib import Path

import pytest
from lightning.pytorch import Trainer
from lightning.pytorch.utilities import rank_zero_info

from ddt_lightning import quiet

REPO = Path(__file__).resolve().parents[1]
# Each known warning as its library words it, one example per entry.
EXAMPLES = {
    quiet.LIGHTNING_WARNINGS[0]: "`isinstance(treespec, LeafSpec)` is deprecated, use `isinstance(treespec, TreeSpec) "
                                 "and treespec.is_leaf()` instead.",
    quiet.LIGHTNING_WARNINGS[1]: "\n    ``ArgumentParser.add_instantiator`` was deprecated in v4.49.0 and will be "
                                 "removed in v5.0.0.\n",
    quiet.LIGHTNING_WARNINGS[2]: "\n    By default only one JsonargparseDeprecationWarning per type is shown.\n",
    quiet.LIGHTNING_WARNINGS[3]: "The ``noload`` loader strategy is deprecated and will be removed in a future release.",
    quiet.LIGHTNING_WARNINGS[4]: "The 'train_dataloader' does not have many workers which may be a bottleneck.",
    quiet.LIGHTNING_WARNINGS[5]: "The number of training batches (7) is smaller than the logging interval "
                                 "Trainer(log_every_n_steps=50). Set a lower value for log_every_n_steps if you want "
                                 "to see logs for the training epoch.",
    quiet.EVAL_WARNINGS[0]: "The dirpath has changed from 'mlruns/cartpole/a/checkpoints' to "
                            "'mlruns/cartpole/b/checkpoints', therefore `best_model_score`, `kth_best_model_path`, "
                            "`kth_value`, `last_model_path` and `best_k_models` won't be reloaded. Only "
                            "`best_model_path` will be reloaded.",
    quiet.SWEEP_WARNINGS[0]: "LightningCLI's args parameter is intended to run from within Python like if it were "
                             "from the command line.",
    quiet.SWEEP_WARNINGS[1]: "RetryHeartbeatStaleTrialCallback is experimental (supported from v2.8.0).",
    quiet.SWEEP_WARNINGS[2]: "Argument ``heartbeat_interval`` is an experimental feature.",
    quiet.SWEEP_WARNINGS[3]: "Heartbeat of storage is supposed to be used with Study.optimize.",
    quiet.SWEEP_WARNINGS[4]: "optuna.storages._heartbeat.fail_stale_trials is experimental (supported from v2.9.0).",
    quiet.SWEEP_WARNINGS[5]: "optuna.visualization.matplotlib._slice.plot_slice is experimental (supported from "
                             "v2.2.0).",
}
KNOWN = quiet.LIGHTNING_WARNINGS + quiet.EVAL_WARNINGS + quiet.SWEEP_WARNINGS


def _module_of(known: quiet.KnownWarning) -> str:
    """A module name the entry's module regex matches."""
    return known.module.replace("\\", "").split("|")[0].strip("()")


def _shown(message: str, category: type[Warning], module: str) -> bool:
    """Whether a warning from ``module`` shows once the known warnings are ignored."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        quiet.ignore_warnings(KNOWN)
        warnings.warn_explicit(message, category, filename=f"{module.replace('.', '/')}.py", lineno=1, module=module)
    return len(caught) == 1


def test_every_known_warning_has_an_example():
    assert set(EXAMPLES) == set(KNOWN)


@pytest.mark.parametrize("known", KNOWN, ids=lambda known: known.message[:40])
def test_a_known_warning_is_ignored_only_from_its_module_and_category(known):
    category, module, message = known.category_class(), _module_of(known), EXAMPLES[known]
    assert not _shown(message, category, module)
    # The same words from the project's own code, or from a module whose name merely starts the same, still show.
    assert _shown(message, category, "ddt_lightning.module")
    assert _shown(message, category, module + "_extra")
    # So do other messages from the same module, and the same message as a different kind of warning.
    assert _shown("something else entirely", category, module)
    other = RuntimeWarning if category is not RuntimeWarning else BytesWarning
    assert _shown(message, other, module)


def test_a_users_deprecation_warning_still_shows():
    assert _shown("my_function is deprecated", DeprecationWarning, "__main__")
    assert _shown("`isinstance(treespec, LeafSpec)` is deprecated", FutureWarning, "my_project.trees")


def test_pytest_ignores_exactly_the_known_warnings():
    # pytest resets warning filters for every test, so its configuration repeats this list entry for entry.
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert config["filterwarnings"] == [
        f"ignore:{known.message}:{known.category}:{known.module}\\Z" for known in KNOWN]


@pytest.fixture
def lightning_messages():
    """The messages Lightning logs while the test runs, with its info messages on."""
    records: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record.getMessage())

    logger = logging.getLogger("lightning.pytorch")
    handler, level = Keep(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    yield records
    logger.removeHandler(handler)
    logger.setLevel(level)


def _trainer() -> Trainer:
    return Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                   enable_model_summary=False)


def test_fit_drops_lightnings_banners_and_keeps_its_other_messages(lightning_messages):
    quiet.fit_console()
    _trainer()
    rank_zero_info("Restoring states from the checkpoint path at best.ckpt")
    assert lightning_messages == ["Restoring states from the checkpoint path at best.ckpt"]


def test_fit_drops_the_seed_line_so_a_bad_setting_is_one_line(monkeypatch):
    from lightning.fabric.utilities.seed import seed_everything

    records: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record.getMessage())

    logger = logging.getLogger("lightning.fabric")  # where the seed logger's records go
    handler, level = Keep(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        quiet.fit_console()
        seed_everything(4)
        monkeypatch.setenv("SLURM_PROCID", "0")  # Lightning then says "[rank: 0] Seed set to 5"
        seed_everything(5)
        logging.getLogger("lightning.fabric.utilities.seed").info("another message of the seed module")
        assert records == ["another message of the seed module"]
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def test_a_sweep_silences_lightning_unless_verbose_and_restores_it_after(lightning_messages):
    quiet.fit_console()
    with quiet.sweep_console(verbose=False):
        _trainer()
        rank_zero_info("Restoring states from the checkpoint path at best.ckpt")
        assert not quiet.lightning_info_shown()  # ... so the test table after fit is not printed either
    assert lightning_messages == []
    assert quiet.lightning_info_shown()
    with quiet.sweep_console(verbose=True):
        _trainer()
    # Verbose brings everything back, the banners included.
    assert [message.split(":")[0] for message in lightning_messages] == ["GPU available", "TPU available", "💡 Tip"]
    lightning_messages.clear()
    _trainer()
    assert lightning_messages == []  # and after the sweep, fit's banners are off again


def test_a_sweep_sets_optunas_verbosity_and_mlflows_store_logger_and_restores_both():
    import optuna

    store = logging.getLogger(quiet.MLFLOW_STORE_LOGGER)
    verbosity, level = optuna.logging.get_verbosity(), store.level
    try:
        optuna.logging.set_verbosity(optuna.logging.DEBUG)
        store.setLevel(logging.DEBUG)
        with quiet.sweep_console(verbose=False):
            # MLflow's "Creating initial MLflow database tables" lines are INFO: a quiet sweep leaves them out.
            assert (optuna.logging.get_verbosity(), store.level) == (optuna.logging.WARNING, logging.WARNING)
        assert (optuna.logging.get_verbosity(), store.level) == (optuna.logging.DEBUG, logging.DEBUG)
        with quiet.sweep_console(verbose=True):
            assert (optuna.logging.get_verbosity(), store.level) == (optuna.logging.INFO, logging.INFO)
    finally:
        optuna.logging.set_verbosity(verbosity)
        store.setLevel(level)


def test_fit_ignores_the_known_lightning_warnings():
    known = quiet.LIGHTNING_WARNINGS[5]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        quiet.fit_console()
        warnings.warn_explicit(EXAMPLES[known], known.category_class(), filename="f.py", lineno=1,
                               module=_module_of(known))
    assert caught == []


def test_a_command_console_drops_the_loggers_experiment_notice_that_fit_shows(lightning_messages, tmp_path):
    from ddt_lightning.tracking import MLFlowLogger

    def new_experiment(name: str) -> None:
        MLFlowLogger(experiment_name=name, tracking_uri=f"sqlite:///{tmp_path}/mlflow.db").experiment

    with quiet.sweep_console(verbose=False):
        new_experiment("quiet")
    new_experiment("shown")
    assert lightning_messages == ["Experiment with name shown not found. Creating it."]


def test_a_sweep_restores_the_warning_filters_it_set():
    with warnings.catch_warnings():
        warnings.resetwarnings()  # none, not even the ones pytest sets
        with quiet.sweep_console(verbose=False):
            # A sweep's trials fit: validate's, test's and predict's own warnings are not among those it ignores.
            assert len(warnings.filters) == len(quiet.LIGHTNING_WARNINGS + quiet.SWEEP_WARNINGS)
        assert warnings.filters == []


def test_each_run_line_reaches_a_pipe_as_its_run_ends(monkeypatch):
    import io
    import sys

    from ddt_lightning.policy.console import Progress

    class Pipe(io.StringIO):
        """stdout as a pipe or log file: what counts is what was flushed."""

        flushed = ""

        def flush(self) -> None:
            self.flushed = self.getvalue()

    pipe = Pipe()
    monkeypatch.setattr(sys, "stdout", pipe)
    progress = Progress(2, 0)
    progress("true seed 0: true return 200.0")
    assert pipe.flushed == "true seed 0: true return 200.0\n"  # before the call ends, not at its end
    progress.close()
