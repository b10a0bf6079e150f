"""Optuna sweeps over fit configs, logged to MLflow as one parent run per study and one child run per trial."""
