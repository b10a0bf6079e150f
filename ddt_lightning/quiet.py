"""What fit and sweep print: Lightning's start-up banners off, and known library warnings ignored one by one.

A warning is ignored only by its exact message, its category and the module it is attributed to, and
only where it comes from a library the project cannot change; the project's own warnings and users'
warnings still show.  Importing this module imports no library.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

# Lightning logs its banners through these loggers (``lightning.pytorch`` points the rank-zero helpers of
# ``lightning_utilities`` and ``lightning.fabric`` at its own ``rank_zero`` logger when it is imported).
BANNERS: dict[str, tuple[str, ...]] = {
    "lightning.pytorch.utilities.rank_zero": ("GPU available:", "TPU available:", "💡 Tip:"),
    "lightning.fabric.utilities.rank_zero": ("GPU available:", "TPU available:", "💡 Tip:"),
    "lightning.pytorch.accelerators.cuda": ("LOCAL_RANK:",),
    # The config's seed_everything, said before anything else: a bad setting's one error line would be two.
    "lightning.fabric.utilities.seed": ("Seed set to",),
}
# Dropped from a sweep's, policy's or online call's console only (a fit shows them): these commands make their
# experiments on purpose, and the line would stand alone among the run lines.
COMMAND_NOTICES: dict[str, tuple[str, ...]] = {
    "lightning.pytorch.loggers.mlflow": ("Experiment with name ",),
}
LIGHTNING_LOGGERS = ("lightning.pytorch", "lightning.fabric")
# MLflow's first-use lines ("Creating initial MLflow database tables...").
MLFLOW_STORE_LOGGER = "mlflow.store.db.utils"


@dataclass(frozen=True)
class KnownWarning:
    """One library warning: a regex for the start of its message, its category's dotted name, its module (a regex).

    The category is named rather than imported, so that this list costs no import; a category in a private
    module is named by its public base class.
    """

    message: str
    category: str
    module: str
    source: str  # where it comes from, and why the project cannot act on it

    def category_class(self) -> type[Warning]:
        """The category, imported."""
        module, _, name = self.category.rpartition(".")
        return getattr(importlib.import_module(module or "builtins"), name)


# Warnings of the libraries that every Lightning subcommand (fit, validate, test, a sweep's trials) meets.
LIGHTNING_WARNINGS = (
    KnownWarning(r"`isinstance\(treespec, LeafSpec\)` is deprecated", "FutureWarning",
                 r"lightning\.pytorch\.utilities\._pytree",
                 "Lightning's copy of torch's tree_flatten builds torch's deprecated LeafSpec (torch >= 2.10)."),
    KnownWarning(r"\s*(``ArgumentParser\.add_instantiator``|``instantiate_classes``|skip_none parameter) was "
                 r"deprecated", "DeprecationWarning", r"lightning\.pytorch\.cli",
                 "LightningCLI calls jsonargparse APIs deprecated in jsonargparse 4.49 "
                 "(category JsonargparseDeprecationWarning)."),
    KnownWarning(r"\s*By default only one JsonargparseDeprecationWarning per type is shown", "DeprecationWarning",
                 r"lightning\.pytorch\.cli", "jsonargparse's note that follows its first deprecation warning."),
    KnownWarning(r"The ``noload`` loader strategy is deprecated", "sqlalchemy.exc.SADeprecationWarning",
                 r"mlflow\.store\.tracking\.sqlalchemy_store",
                 "MLflow's SQL store uses a loader that SQLAlchemy 2.1 deprecates."),
    KnownWarning(r"The '\w+' does not have many workers", "lightning.fabric.utilities.warnings.PossibleUserWarning",
                 r"lightning\.pytorch\.trainer\.connectors\.data_connector",
                 "Lightning's advice for loaders that read files; ours hand over whole batches already in memory, "
                 "where worker processes only add overhead."),
    KnownWarning(r"The number of training batches \(\d+\) is smaller than the logging interval",
                 "lightning.fabric.utilities.warnings.PossibleUserWarning", r"lightning\.pytorch\.loops\.fit_loop",
                 "Lightning's advice for a short epoch (a small .npz file); log_every_n_steps paces only metrics "
                 "logged every step, and the project's module logs its training metrics once per epoch."),
)
# Warnings of validate, test and predict from a checkpoint: each such call logs to a run (and a checkpoint folder) of
# its own, and the ModelCheckpoint state the warning says is not reloaded matters only to a resumed fit.
EVAL_WARNINGS = (
    KnownWarning(r"The dirpath has changed from", "UserWarning", r"lightning\.pytorch\.callbacks\.model_checkpoint",
                 "ModelCheckpoint restoring a checkpoint's state into another folder (validate, test, predict)."),
)
# Warnings that only a sweep meets: Optuna marks the APIs it uses as experimental (attributed to our call sites),
# and its trials run the CLI.
EXPERIMENTAL = "optuna.exceptions.ExperimentalWarning"
SWEEP_WARNINGS = (
    KnownWarning(r"LightningCLI's args parameter is intended to run from within Python", "UserWarning",
                 r"lightning\.pytorch\.cli",
                 "A trial calls the CLI with its own args while sys.argv holds the sweep command's."),
    KnownWarning(r"RetryHeartbeatStaleTrialCallback is experimental", EXPERIMENTAL, r"ddt_lightning\.sweep\.storage",
                 "Optuna's retry of dead workers' trials."),
    # Python < 3.12 attributes this one and the next to Optuna's own code; 3.12 skips Optuna's frames to our call.
    KnownWarning(r"Argument ``heartbeat_interval`` is an experimental feature", EXPERIMENTAL,
                 r"(optuna\._experimental|ddt_lightning\.sweep\.storage)", "Optuna's heartbeats on RDB storage."),
    KnownWarning(r"Heartbeat of storage is supposed to be used with Study\.optimize", "UserWarning",
                 r"(optuna\.study\.study|ddt_lightning\.sweep\.worker)",
                 "Optuna on RDB storage: the sweep asks and tells itself and beats in a thread of its own."),
    KnownWarning(r"optuna\.storages\._heartbeat\.fail_stale_trials is experimental", EXPERIMENTAL,
                 r"ddt_lightning\.sweep\.storage", "Optuna's stale-trial check on RDB storage."),
    KnownWarning(r"optuna\.visualization\.matplotlib\._\w+\.plot_\w+ is experimental", EXPERIMENTAL,
                 r"ddt_lightning\.sweep\.figures", "Optuna's matplotlib plots."),
)


def ignore_warnings(known: tuple[KnownWarning, ...]) -> None:
    """Ignore each of ``known`` in this process, matched by message, category and the whole module name."""
    for warning in known:
        warnings.filterwarnings("ignore", message=warning.message, category=warning.category_class(),
                                module=warning.module + r"\Z")


_RANK_PREFIX = re.compile(r"^\[rank: \d+\] ")


class _DropBanners(logging.Filter):
    """Drop the log records whose message starts with one of ``prefixes``, unless a verbose sweep runs."""

    # A verbose sweep shows everything, banners included, though each trial's fit turns them off again.
    shown = False

    def __init__(self, prefixes: tuple[str, ...]) -> None:
        super().__init__()
        self.prefixes = prefixes

    def filter(self, record: logging.LogRecord) -> bool:
        # Lightning prefixes "[rank: N] " where a launcher sets RANK, LOCAL_RANK or SLURM_PROCID.
        return _DropBanners.shown or not _RANK_PREFIX.sub("", record.getMessage()).startswith(self.prefixes)


def banners_off() -> None:
    """Drop Lightning's start-up banners (devices, tips, the seed); its other messages still show."""
    for name, prefixes in BANNERS.items():
        logger = logging.getLogger(name)
        if not any(isinstance(existing, _DropBanners) for existing in logger.filters):
            logger.addFilter(_DropBanners(prefixes))


def fit_console() -> None:
    """Set up the console of a Lightning subcommand: banners off, the known library warnings ignored."""
    banners_off()
    ignore_warnings(LIGHTNING_WARNINGS)


@contextlib.contextmanager
def sweep_console(verbose: bool) -> Iterator[None]:
    """Within the block, the console of a sweep: unless ``verbose``, Lightning, Optuna and MLflow say only warnings.

    ``verbose`` shows Lightning's banners too.  The known warnings are ignored either way.  Levels and warning
    filters are restored on exit.  Imports Lightning, whose import sets its loggers' levels.
    """
    import lightning.pytorch  # noqa: F401 - imported first: its import resets the levels set below
    import optuna

    loggers = [logging.getLogger(name) for name in (*LIGHTNING_LOGGERS, MLFLOW_STORE_LOGGER)]
    levels = [logger.level for logger in loggers]
    optuna_level = optuna.logging.get_verbosity()
    banners_shown = _DropBanners.shown
    notices = {name: _DropBanners(prefixes) for name, prefixes in COMMAND_NOTICES.items()}
    for name, notice in notices.items():
        logging.getLogger(name).addFilter(notice)
    with warnings.catch_warnings():
        banners_off()
        _DropBanners.shown = verbose
        ignore_warnings(LIGHTNING_WARNINGS + SWEEP_WARNINGS)
        optuna.logging.set_verbosity(optuna.logging.INFO if verbose else optuna.logging.WARNING)
        for logger in loggers:
            logger.setLevel(logging.INFO if verbose else logging.WARNING)
        try:
            yield
        finally:
            _DropBanners.shown = banners_shown
            for name, notice in notices.items():
                logging.getLogger(name).removeFilter(notice)
            optuna.logging.set_verbosity(optuna_level)
            for logger, level in zip(loggers, levels):
                logger.setLevel(level)


def lightning_info_shown() -> bool:
    """Whether Lightning's info messages show; a sweep turns them off for its trials, and the test tables too."""
    return logging.getLogger("lightning.pytorch").isEnabledFor(logging.INFO)
