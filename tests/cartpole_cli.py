"""The paper's CartPole config and CLI overrides that shrink it to a few seconds, shared by the CLI tests, and a
tiny CartPole datamodule for tests that build the model in Python."""

from pathlib import Path

from ddt_lightning.data import GymPreferenceDataModule

REPO = Path(__file__).resolve().parents[1]
CARTPOLE = str(REPO / "configs" / "cartpole.yaml")
# 12 short rollouts split 6/3/3, 60 training pairs of 5-step snippets, 2 epochs, on the CPU (the config's
# accelerator is auto: a GPU where there is one).
TINY = [
    "--trainer.accelerator", "cpu", "--trainer.max_epochs", "2", "--trainer.enable_progress_bar", "false",
    "--data.init_args.num_trajectories", "12", "--data.init_args.horizon", "30",
    "--data.init_args.snippet_length", "5", "--data.init_args.num_train_pairs", "60",
    "--data.init_args.num_val_pairs", "20", "--data.init_args.num_test_pairs", "20",
    "--data.init_args.val_fraction", "0.25", "--data.init_args.test_fraction", "0.25",
]


def tiny_cartpole_data(num_train_pairs: int = 96, batch_size: int = 16) -> GymPreferenceDataModule:
    """A few seconds' CartPole preference data: 30 rollouts of 20 steps, 5-step snippets."""
    return GymPreferenceDataModule(
        num_trajectories=30, horizon=20, snippet_length=5, num_train_pairs=num_train_pairs, num_val_pairs=10,
        num_test_pairs=10, ties="half", cache_dir=None, batch_size=batch_size,
    )
