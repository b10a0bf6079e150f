"""The ``ddt-lightning`` command: LightningCLI subcommands (fit, validate, test, predict)."""

from __future__ import annotations

import importlib
import inspect
import sys
from typing import Any

from lightning.pytorch import Trainer
from lightning.pytorch.callbacks import ProgressBar
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from ddt_lightning import quiet
from ddt_lightning.checkpoints import load_checkpoint
from ddt_lightning.checks import ConfigError, require
from ddt_lightning.data.datamodules import PreferenceDataModule
from ddt_lightning.module import DDTRewardModel
from ddt_lightning.tracking import LogConfigToRun, MLFlowLogger


class DDTLightningCLI(LightningCLI):
    """LightningCLI with the data chosen by ``class_path``, the model sized by the data, and a test after fit."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        """Link the data's feature count into the model and add the ``test_after_fit`` switch."""
        parser.link_arguments("data.input_dim", "model.input_dim", apply_on="instantiate")
        parser.add_argument(
            "--test_after_fit", type=bool, default=True,
            help="After fit, evaluate the best checkpoint on the test split and log test/* to the same run.",
        )

    def instantiate_trainer(self, **kwargs: Any) -> Trainer:
        """Build the Trainer; ``trainer.enable_progress_bar: false`` also drops a progress bar configured as callback."""
        config = self.config_init[self.subcommand] if self.subcommand else self.config_init
        trainer_config = config["trainer"]
        if trainer_config.get("enable_progress_bar") is False and trainer_config.get("callbacks"):
            trainer_config["callbacks"] = [c for c in trainer_config["callbacks"] if not isinstance(c, ProgressBar)]
        return super().instantiate_trainer(**kwargs)

    def _parse_ckpt_path(self) -> None:
        # Check the checkpoint with our safe loader first, so a bad file fails in one line.
        subcommand = self.config.get("subcommand")
        ckpt_path = self.config[subcommand].get("ckpt_path") if subcommand else None
        if ckpt_path and ckpt_path not in ("last", "best", "hpc", "registry"):
            hyper_parameters = load_checkpoint(ckpt_path).get("hyper_parameters", {})
            accepted = set(inspect.signature(DDTRewardModel.__init__).parameters) | {"_instantiator"}
            unknown = sorted(set(hyper_parameters) - accepted)
            require(not unknown, "ckpt_path", f"a checkpoint of a DDTRewardModel (unknown hyperparameters {unknown})",
                    ckpt_path)
        super()._parse_ckpt_path()

    def _load_weights_only(self) -> None:
        # Trainer methods default to weights_only=None; loading a checkpoint must never run code from it.
        kwargs = self.config_init[self.subcommand]
        if kwargs.get("weights_only") is None:
            kwargs["weights_only"] = True

    def before_validate(self) -> None:
        """Load checkpoints with ``weights_only=True``."""
        self._load_weights_only()

    def before_test(self) -> None:
        """Load checkpoints with ``weights_only=True``."""
        self._load_weights_only()

    def before_predict(self) -> None:
        """Load checkpoints with ``weights_only=True``."""
        self._load_weights_only()

    def before_fit(self) -> None:
        """Refuse flags the model's own stepping ignores; load ``weights_only``; resolve ``--ckpt_path last``."""
        self._load_weights_only()
        # The model steps its own optimizer (manual optimization), so these Trainer flags cannot apply.
        require(self.trainer.gradient_clip_val is None, "trainer.gradient_clip_val",
                "null (DDTRewardModel steps its optimizer itself)", self.trainer.gradient_clip_val)
        require(self.trainer.accumulate_grad_batches == 1, "trainer.accumulate_grad_batches",
                "1 (DDTRewardModel steps its optimizer itself)", self.trainer.accumulate_grad_batches)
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
        """Evaluate the best checkpoint (or the final weights without one) on the test split."""
        if not self.config[self.subcommand].get("test_after_fit", True):
            return
        checkpoint = self.trainer.checkpoint_callback
        has_best = checkpoint is not None and getattr(checkpoint, "best_model_path", "")
        self.trainer.test(self.model, datamodule=self.datamodule, ckpt_path="best" if has_best else None,
                          weights_only=True, verbose=quiet.lightning_info_shown())


def cli_main(args: list[str] | None = None, trainer_defaults: dict | None = None) -> DDTLightningCLI:
    """Run the CLI on ``args`` (default: ``sys.argv[1:]``); ``trainer_defaults["callbacks"]`` adds callbacks."""
    quiet.fit_console()
    return DDTLightningCLI(
        DDTRewardModel,
        PreferenceDataModule,
        subclass_mode_data=True,
        save_config_callback=LogConfigToRun,
        save_config_kwargs={"overwrite": True},
        args=args,
        auto_configure_optimizers=False,
        trainer_defaults=trainer_defaults,
    )


# Commands beyond LightningCLI's, as "module:function", imported only when used.
EXTRA_COMMANDS: dict[str, str] = {
    "explain": "ddt_lightning.explain:main",
    "sweep": "ddt_lightning.sweep.command:main",
}


def main() -> None:
    """Console-script entry point: an extra command by name, else the LightningCLI.

    A :class:`ConfigError` (an invalid setting or input file), even when wrapped by
    jsonargparse, prints one line and exits with status 2 instead of a traceback;
    any other exception is a bug and keeps its traceback.
    """
    command = sys.argv[1] if len(sys.argv) > 1 else ""
    try:
        if command in EXTRA_COMMANDS:
            module_name, function_name = EXTRA_COMMANDS[command].split(":")
            module = importlib.import_module(module_name)
            sys.exit(getattr(module, function_name)(sys.argv[2:]))
        cli_main()
    except Exception as error:
        config_error = find_config_error(error)
        if config_error is None:
            raise
        print(f"error: {config_error}", file=sys.stderr)
        sys.exit(2)


def find_config_error(error: BaseException) -> ConfigError | None:
    """The :class:`ConfigError` behind ``error``, if any (jsonargparse wraps errors raised while instantiating)."""
    seen: set[int] = set()
    current: BaseException | None = error
    while current is not None and id(current) not in seen:
        if isinstance(current, ConfigError):
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None
