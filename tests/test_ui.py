"""``ddt-lightning ui``: the links it prints open each experiment's runs table in model-training mode."""

import subprocess
import sys

from mlflow import MlflowClient

from ddt_lightning.ui import main as ui_main


def test_links_name_every_experiment_with_the_model_training_mode(tmp_path, capsys):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(tracking_uri=uri)
    cartpole = client.create_experiment("cartpole", artifact_location=(tmp_path / "a").as_uri())
    sweep = client.create_experiment("cartpole-sweep", artifact_location=(tmp_path / "b").as_uri())
    assert ui_main(["--tracking-uri", uri, "--port", "5123", "--links-only"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"MLflow UI on {uri} at http://127.0.0.1:5123; each experiment's runs (model-training mode):"
    # Sorted by name; MLflow's own "Default" experiment is listed too.
    assert [line.split()[0] for line in lines[1:]] == ["Default", "cartpole", "cartpole-sweep"]
    assert lines[2].split()[1] == f"http://127.0.0.1:5123/#/experiments/{cartpole}/runs?workflowType=machine_learning"
    assert lines[3].split()[1] == f"http://127.0.0.1:5123/#/experiments/{sweep}/runs?workflowType=machine_learning"


def test_a_port_out_of_range_is_one_line_and_exit_2(tmp_path):
    result = subprocess.run([sys.executable, "-m", "ddt_lightning", "ui", "--port", "70000", "--links-only",
                             "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr == "error: --port must be an integer in [1, 65535] but got 70000.\n"
