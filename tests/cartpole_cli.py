"""The paper's CartPole config and CLI overrides that shrink it to a few seconds, shared by the CLI tests."""

from pathlib import Path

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
