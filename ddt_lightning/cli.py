"""The LightningCLI subcommands of ``ddt-lightning`` (fit, validate, test, predict); the command is :mod:`.entry`."""

from __future__ import annotations

import inspect
import re
import sys
from typing import Any, NoReturn

from lightning.pytorch import Trainer
from lightning.pytorch.accelerators import AcceleratorRegistry
from lightning.pytorch.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import ProgressBar
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI, instantiate_class
from jsonargparse import Namespace

from ddt_lightning import quiet
from ddt_lightning.checkpoints import load_checkpoint, reward_net_config_of
from ddt_lightning.checks import ConfigError, first_line, require
from ddt_lightning.data import PreferenceDataModule
from ddt_lightning.entry import find_config_error, main  # noqa: F401  (the console entry point, also importable here)
from ddt_lightning.entry import project_wording
from ddt_lightning.interrupt import InterruptBetweenBatches, InterruptSeen
from ddt_lightning.mlp_reward import MLPReward
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.reward_nets import reward_net_class
from ddt_lightning.tracking import LogConfigToRun, MLFlowLogger
from ddt_lightning.tree import SoftDecisionTree


#: The ``--ckpt_path`` values that name a checkpoint for Lightning to find rather than give a file.
NAMED_CHECKPOINTS = ("last", "best", "hpc", "registry")


class OneLineErrorParser(LightningArgumentParser):
    """LightningCLI's parser, with a refused setting printed as one ``error:`` line (exit status 2)."""

    def error(self, message: str, ex: Exception | None = None) -> NoReturn:
        """Print ``error: <message>`` on one line and exit 2; jsonargparse's own tries still raise."""
        if not self.exit_on_error:  # jsonargparse parses with this off when it tries alternatives, and catches it
            super().error(message, ex)
        # The stock handler prints the whole usage (about 50 lines) above the one line that says what is wrong.
        print(f"error: {fit_wording(readable_parser_error(' '.join(message.split())))}", file=sys.stderr)
        sys.exit(2)


#: The settings of the project's reward nets: ``--model.<name>`` with one of these is meant for the reward net.
REWARD_NET_SETTINGS = frozenset(name for net in (SoftDecisionTree, MLPReward)
                                for name in inspect.signature(net).parameters)


def fit_wording(message: str) -> str:
    """A refusal in the project's wording; an unknown ``--model.<name>`` that a reward net takes says where it goes."""
    worded = project_wording(message)
    if not message.startswith("unrecognized arguments:"):
        return worded
    # The tree's settings sit one level down (--model.reward_net.init_args.depth), where papers write --model.depth.
    meant = [name for name in re.findall(r"--model\.(\w+)(?![\w.])", message) if name in REWARD_NET_SETTINGS]
    if not meant:
        return worded
    return (f"{worded.removesuffix('.')}; a reward net's own setting goes under --model.reward_net.init_args "
            f"(--model.reward_net.init_args.{meant[0]}).")


# A ``class_path`` section (``data``, ``model.reward_net``, the data's ``true_reward``) is typed as "the class or
# None", so jsonargparse reports a typo inside it against both: the class's reason, then None's "Expected a <class
# 'NoneType'>" with the given value's repr. Nested sections nest the whole report.
_OR_NONE_UNION = re.compile(r"Does not validate against any of the Union subtypes Subtypes: "
                            r"\[<class '[^']+'>, <class 'NoneType'>\] Errors: - ")
_NONE_ALTERNATIVE = re.compile(r" - Expected a <class 'NoneType'> Given value type: .*?(?= - Expected a <class "
                               r"'NoneType'>|$)")


def readable_parser_error(message: str) -> str:
    """jsonargparse's message for a ``class_path`` section, at any depth, cut to the class's one reason."""
    readable = _NONE_ALTERNATIVE.sub("", _OR_NONE_UNION.sub("", message))
    # Any other Union (several classes) keeps jsonargparse's whole message: each reason may be the one that matters.
    return message if "Does not validate against any of the Union subtypes" in readable else readable


class DDTLightningCLI(LightningCLI):
    """LightningCLI with the data chosen by ``class_path``, the reward net sized by the data, and a test after fit."""

    #: The ``trainer.logger`` spec that :meth:`instantiate_trainer` builds (see :meth:`instantiate_classes`).
    _deferred_logger: Namespace | list[Namespace] | None = None

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        """Link the data's feature count into the reward net and add the ``test_after_fit`` switch."""
        parser.link_arguments("data.input_dim", "model.reward_net.init_args.input_dim", apply_on="instantiate")
        parser.add_argument(
            "--test_after_fit", type=bool, default=True,
            help="After fit, evaluate the best checkpoint on the test split and log test/* to the same run.",
        )

    def instantiate_classes(self) -> None:
        """Build the data, model and trainer; a reward net ``input_dim`` that was given must be the data's."""
        config = self.config[self.subcommand] if self.subcommand else self.config
        given = config.get("model.reward_net.init_args.input_dim")
        # Building an MLflow logger opens its store, and creates it (with MLflow's INFO lines) where there is none.
        # jsonargparse builds trainer.logger before the model, so a setting the model refuses would leave a store
        # behind and print those lines above its one-line error: the logger is built with the Trainer instead.
        logger = config.get("trainer.logger")
        self._deferred_logger = logger if is_class_spec(logger) else None
        if self._deferred_logger is not None:
            config["trainer.logger"] = None
        try:
            super().instantiate_classes()
        finally:
            if self._deferred_logger is not None:
                config["trainer.logger"] = logger
        expected = self.datamodule.input_dim
        if given is None or given == expected:
            return
        # With --ckpt_path the value is the checkpoint's (LightningCLI reads its settings into the config); else the
        # user wrote it, and the link that fills it from the data would silently replace it.
        ckpt_path = config.get("ckpt_path")
        if ckpt_path and ckpt_path not in NAMED_CHECKPOINTS:
            raise ConfigError(f"ckpt_path must be a checkpoint of a reward net for the data's {expected} input "
                              f"features but got {str(ckpt_path)!r} (its reward net takes {given}).")
        require(False, "model.reward_net.init_args.input_dim", f"left out or the data's input_dim ({expected})", given)

    def instantiate_trainer(self, **kwargs: Any) -> Trainer:
        """Build the Trainer; ``trainer.enable_progress_bar: false`` also drops a progress bar configured as callback."""
        config = self.config_init[self.subcommand] if self.subcommand else self.config_init
        trainer_config = config["trainer"]
        if trainer_config.get("enable_progress_bar") is False and trainer_config.get("callbacks"):
            trainer_config["callbacks"] = [c for c in trainer_config["callbacks"] if not isinstance(c, ProgressBar)]
        if isinstance(trainer_config.get("accelerator"), str):
            require_available_accelerator(trainer_config["accelerator"])
        if self._deferred_logger is not None:
            specs = self._deferred_logger
            trainer_config["logger"] = ([instantiate_class((), spec.as_dict()) for spec in specs]
                                        if isinstance(specs, list) else instantiate_class((), specs.as_dict()))
        try:
            return super().instantiate_trainer(**kwargs)
        except ConfigError:
            raise
        except (MisconfigurationException, ValueError, TypeError) as error:
            # The Trainer checks its flags (devices, strategy, num_nodes) as it is built and raises these with a
            # message meant for the user, which a traceback would bury.
            raise ConfigError(f"trainer settings must be ones Lightning can run here but got ones it refuses "
                              f"({first_line(error).rstrip('.')}).") from None

    def _parse_ckpt_path(self) -> None:
        # Check the checkpoint with our safe loader first, so a bad file fails in one line; LightningCLI then
        # reads its hyperparameters (the reward net's config among them) into the config.
        subcommand = self.config.get("subcommand")
        ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
        if ckpt_path and ckpt_path not in NAMED_CHECKPOINTS:
            checkpoint = load_checkpoint(ckpt_path)
            reward_net = reward_net_config_of(checkpoint, ckpt_path)
            accepted = set(inspect.signature(DDTRewardModel.__init__).parameters) - {"self"}
            unknown = sorted(set(checkpoint["hyper_parameters"]) - accepted)
            require(not unknown, "ckpt_path", f"a checkpoint of a DDTRewardModel (unknown hyperparameters {unknown})",
                    ckpt_path)
            # LightningCLI has no --import: a flag that names the class is what imports its module here.
            reward_net_class(reward_net, arg="ckpt_path's model.reward_net",
                             how_to_import=f"name it with --model.reward_net {reward_net.get('class_path')}")
        super()._parse_ckpt_path()

    def _before_run(self) -> None:
        """Build the data, and load checkpoints ``weights_only``."""
        # The data are built (once, then kept) before the Trainer runs: a setting that only the data can refuse
        # (more pairs than the rollouts hold) then fails before the logger makes an MLflow run, not in setup.
        self.datamodule.data
        # Trainer methods default to weights_only=None; loading a checkpoint must never run code from it.
        kwargs = self.config_init[self.subcommand]
        if kwargs.get("weights_only") is None:
            kwargs["weights_only"] = True

    def _before_evaluation(self) -> None:
        self._before_run()
        quiet.ignore_warnings(quiet.EVAL_WARNINGS)

    def before_validate(self) -> None:
        """Build the data; load checkpoints with ``weights_only=True``."""
        self._before_evaluation()

    def before_test(self) -> None:
        """Build the data; load checkpoints with ``weights_only=True``."""
        self._before_evaluation()

    def before_predict(self) -> None:
        """Build the data; load checkpoints with ``weights_only=True``."""
        self._before_evaluation()

    def before_fit(self) -> None:
        """Build the data; load checkpoints ``weights_only``; resolve ``--ckpt_path last`` to the newest unfinished
        MLflow run."""
        self._before_run()
        kwargs = self.config_init[self.subcommand]
        logger = self.trainer.logger
        if kwargs.get("ckpt_path") != "last" or not isinstance(logger, MLFlowLogger):
            return
        run_id = logger.latest_unfinished_run()
        if run_id is None:
            return  # nothing to resume: Lightning warns and trains from scratch
        logger.resume_run(run_id)
        kwargs["ckpt_path"] = str(logger.last_checkpoint(run_id))

    def after_fit(self) -> None:
        """Evaluate the best checkpoint (or the final weights without one) on the test split; say where the run is."""
        if self.config[self.subcommand].get("test_after_fit", True):
            checkpoint = self.trainer.checkpoint_callback
            has_best = checkpoint is not None and getattr(checkpoint, "best_model_path", "")
            self.trainer.test(self.model, datamodule=self.datamodule, ckpt_path="best" if has_best else None,
                              weights_only=True, verbose=quiet.lightning_info_shown())
        self._say_which_run()

    def after_validate(self) -> None:
        """Say which MLflow run holds the metrics (validate and test log into a run of their own)."""
        self._say_which_run()

    after_test = after_validate  # predict logs nothing, so it makes no run to name

    def _say_which_run(self) -> None:
        logger = self.trainer.logger
        # A sweep's trials (Lightning's info off) report their runs in the sweep's own lines instead.
        if isinstance(logger, MLFlowLogger) and self.trainer.is_global_zero and logger.run_id \
                and quiet.lightning_info_shown():
            # The run id is what explain, policy and load_reward take; without this line it shows only in paths.
            print(f"MLflow run {logger.run_id} (experiment {logger.experiment_name!r} in {logger.tracking_uri}); "
                  "`ddt-lightning ui` shows it")


def is_class_spec(value: Any) -> bool:
    """Whether a parsed setting is a ``class_path`` spec (or a non-empty list of them) still to be built."""
    if isinstance(value, list):
        return bool(value) and all(is_class_spec(item) for item in value)
    return isinstance(value, Namespace) and "class_path" in value


def require_available_accelerator(name: str) -> None:
    """Require ``trainer.accelerator`` to name an accelerator this machine has (Lightning's check is a traceback)."""
    available = {key for key in AcceleratorRegistry.available_accelerators()
                 if AcceleratorRegistry[key]["accelerator"].is_available()}
    if available & {"cuda", "mps"}:
        available.add("gpu")  # Lightning's alias for whichever of the two is present
    choices = ["auto", *sorted(available)]
    require(name in choices, "trainer.accelerator", f"one this machine has ({', '.join(choices)})", name)


def cli_main(args: list[str] | None = None, trainer_defaults: dict | None = None, run: bool = True
             ) -> DDTLightningCLI:
    """Run the CLI on ``args`` (default: ``sys.argv[1:]``); ``trainer_defaults["callbacks"]`` adds callbacks;
    ``run=False`` only builds the model, data and trainer (``args`` then name no subcommand).

    Raises:
        KeyboardInterrupt: after a Ctrl-C, once the run is closed KILLED (Lightning itself exits with status 1).
    """
    quiet.fit_console()
    trainer_defaults = dict(trainer_defaults or {})
    given = trainer_defaults.get("callbacks") or []
    interrupts = InterruptSeen()
    # Every run closes its MLflow run cleanly on Ctrl-C (ddt_lightning.interrupt says why this needs a callback).
    trainer_defaults["callbacks"] = [InterruptBetweenBatches(), interrupts,
                                     *(given if isinstance(given, list) else [given])]
    try:
        return DDTLightningCLI(
            DDTRewardModel,
            PreferenceDataModule,
            subclass_mode_data=True,
            parser_class=OneLineErrorParser,
            # A flag in full only (jsonargparse 5 makes this its default): --trainer.max_epoch is a typo, not max_epochs.
            parser_kwargs={"allow_abbrev": False},
            save_config_callback=LogConfigToRun,
            save_config_kwargs={"overwrite": True},
            args=args,
            auto_configure_optimizers=False,
            trainer_defaults=trainer_defaults,
            run=run,
        )
    except SystemExit:
        if not interrupts.seen:
            raise
        if quiet.lightning_info_shown():  # a sweep's trials leave the message to the sweep
            print("interrupted: the MLflow run is KILLED and its last checkpoint kept; add --ckpt_path last to the "
                  "same command to resume it", file=sys.stderr)
        raise KeyboardInterrupt from None
