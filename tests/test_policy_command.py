"""``ddt-lightning policy`` end to end on a tiny CartPole reward: the MLflow runs and results a call writes, resume,
and the one-line answer to each bad input (given before any run exists)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import mlflow.artifacts
import numpy as np
import pytest
import torch
import yaml
from mlflow.tracking import MlflowClient

from conftest import CARTPOLE, REPO, tiny_cli_args
from ddt_lightning.policy.command import main
from ddt_lightning.policy.config import load_policy_config
from ddt_lightning.policy.runs import Parent, create_child, setting_differences

POLICY_CARTPOLE = REPO / "configs" / "policy_cartpole.yaml"
# Short episodes, so that a few rollouts of 8 envs x 32 steps end episodes (and log the learning curve).
TINY_POLICY = {"horizon": 40, "timesteps": 768, "seeds": 1, "eval": {"episodes": 3, "seed": 100}}
ROLLOUT = 8 * 32  # the config's n_envs * n_steps: PPO logs once per rollout
# The fit keeps only what the policy command reads: the best checkpoint, in a run of the store.
LEAN_FIT = ["--test_after_fit", "false", "--trainer.log_every_n_steps", "1",
            "--trainer.logger.init_args.log_model", "false", "--trainer.callbacks",
            '[{"class_path": "lightning.pytorch.callbacks.ModelCheckpoint", "init_args": {"monitor": "val/pref_acc", '
            '"mode": "max", "filename": "best-{epoch}"}}]']


@dataclass(frozen=True)
class TinyReward:
    """A reward fit in a folder of its own, its store and the policy config the calls use."""

    folder: Path
    checkpoint: Path
    run_id: str
    uri: str
    config: Path


@pytest.fixture(scope="module")
def tiny_reward(tmp_path_factory: pytest.TempPathFactory) -> TinyReward:
    """One tiny CartPole tree fit for the whole module (in-process, a few seconds)."""
    from ddt_lightning.cli import cli_main

    folder = tmp_path_factory.mktemp("policy")
    uri = f"sqlite:///{folder}/mlruns/mlflow.db"
    cli = cli_main(["fit", "--config", CARTPOLE, *tiny_cli_args(max_epochs=1, cache_dir=folder / "cache"),
                    "--trainer.logger.init_args.tracking_uri", uri, *LEAN_FIT])
    run_id = cli.trainer.logger.run_id
    (checkpoint,) = sorted((folder / "mlruns").glob(f"*/{run_id}/checkpoints/best-*.ckpt"))
    config = yaml.safe_load(POLICY_CARTPOLE.read_text())
    config.update(TINY_POLICY)
    path = folder / "policy.yaml"
    path.write_text(yaml.safe_dump(config))
    return TinyReward(folder, checkpoint, run_id, uri, path)


def call(tiny: TinyReward, *flags: str) -> int:
    """Run the command against the tiny reward's store."""
    return main(["--config", str(tiny.config), "--reward-ckpt", str(tiny.checkpoint), "--tracking-uri", tiny.uri,
                 *flags])


def policy_runs(tiny: TinyReward) -> tuple[MlflowClient, list, list]:
    """The client, the parent runs and the child runs of the reward's policy experiment."""
    client = MlflowClient(tiny.uri)
    experiment = client.get_experiment_by_name("cartpole-policy")
    runs = client.search_runs([experiment.experiment_id]) if experiment else []
    return (client, [r for r in runs if r.data.tags.get("ddt_policy.role") == "parent"],
            [r for r in runs if r.data.tags.get("ddt_policy.role") == "run"])


def family(tiny: TinyReward, parent_id: str) -> tuple[MlflowClient, object, list]:
    """The client, a parent run and its child runs."""
    client, parents, children = policy_runs(tiny)
    (parent,) = [p for p in parents if p.info.run_id == parent_id]
    return client, parent, [c for c in children if c.data.tags["mlflow.parentRunId"] == parent_id]


def artifact_json(run, path: str) -> dict:
    return mlflow.artifacts.load_dict(f"{run.info.artifact_uri}/{path}")


@pytest.fixture(scope="module")
def smoke(tiny_reward: TinyReward) -> dict:
    """One call with the true, soft and hard variants, one seed; its parent's id and what it printed."""
    import contextlib
    import io

    before = {p.info.run_id for p in policy_runs(tiny_reward)[1]}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = call(tiny_reward, "--variants", "true,soft,hard")
    (parent,) = [p for p in policy_runs(tiny_reward)[1] if p.info.run_id not in before]
    return {"status": status, "parent_id": parent.info.run_id, "stdout": out.getvalue()}


@pytest.mark.slow
def test_a_call_makes_one_finished_parent_tagged_with_the_reward_and_one_finished_child_per_run(tiny_reward, smoke):
    assert smoke["status"] == 0
    client, parent, children = family(tiny_reward, smoke["parent_id"])
    assert parent.info.status == "FINISHED"
    assert parent.data.tags["ddt_policy.reward_run_id"] == tiny_reward.run_id
    assert parent.data.tags["ddt_policy.reward_checkpoint"] == str(tiny_reward.checkpoint.resolve())
    results = artifact_json(parent, "policy/results.json")
    assert results["reward"]["checkpoint"] == str(tiny_reward.checkpoint.resolve())  # as the tag, from any folder
    # The experiment is the reward's own, suffixed, and marked as model training.
    experiment = client.get_experiment(parent.info.experiment_id)
    assert experiment.name == "cartpole-policy"
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"
    assert sorted((c.data.tags["ddt_policy.variant"], c.data.tags["ddt_policy.seed"]) for c in children) == [
        ("hard", "0"), ("soft", "0"), ("true", "0")]
    for child in children:
        assert child.data.tags["mlflow.parentRunId"] == parent.info.run_id
        assert child.info.status == "FINISHED"
        assert "policy/" + f"{child.data.tags['ddt_policy.variant']}-seed0.zip" in {
            a.path for a in client.list_artifacts(child.info.run_id, "policy")}


@pytest.mark.slow
def test_results_json_holds_every_per_seed_number_and_the_aggregates_the_parent_logs(tiny_reward, smoke):
    client, parent, children = family(tiny_reward, smoke["parent_id"])
    results = artifact_json(parent, "policy/results.json")
    assert {"parent_run_id", "reward", "settings", "variants", "seeds", "runs", "random", "aggregates",
            "p_soft_beats_hard"} <= set(results)
    assert results["parent_run_id"] == parent.info.run_id
    assert [(r["variant"], r["seed"]) for r in results["runs"]] == [("true", 0), ("soft", 0), ("hard", 0)]
    by_run = {c.info.run_id: c for c in children}
    for run in results["runs"]:
        evaluation = run["eval"]
        # Three evaluation episodes of 40 steps: each true return counts in-limit steps, at most 40.
        assert len(evaluation["true_returns"]) == 3 and all(0 <= r <= 40 for r in evaluation["true_returns"])
        assert evaluation["true_return_mean"] == pytest.approx(np.mean(evaluation["true_returns"]))
        child = by_run[run["run_id"]]
        assert child.data.metrics["eval/true_return_mean"] == pytest.approx(evaluation["true_return_mean"])
        assert artifact_json(child, "policy/result.json") == run
    assert set(results["aggregates"]) == {"true", "soft", "hard", "random"}
    assert len(results["random"]) == 1 and len(results["random"][0]["true_returns"]) == 3
    for name, row in results["aggregates"].items():
        # One seed: the IQM and both ends of its CI are that seed's mean true return.
        seeds = results["random"] if name == "random" else [r for r in results["runs"] if r["variant"] == name]
        mean = (seeds[0] if name == "random" else seeds[0]["eval"])["true_return_mean"]
        assert row["iqm"] == row["ci_low"] == row["ci_high"] == pytest.approx(mean)
        assert parent.data.metrics[f"agg/{name}/iqm"] == pytest.approx(row["iqm"])
    # The true-reward policy is 100% of itself, where it beats random (768 steps may not): else there is no scale.
    aggregates = results["aggregates"]
    beats_random = aggregates["true"]["iqm"] > aggregates["random"]["iqm"]
    assert aggregates["true"]["pct_true"] == (pytest.approx(100.0) if beats_random else None)
    assert {a.path for a in client.list_artifacts(parent.info.run_id, "figures")} == {
        "figures/final_iqm.png", "figures/learning_curves.png"}


@pytest.mark.slow
def test_two_workers_give_each_run_the_results_it_gets_in_process(tiny_reward, smoke, monkeypatch):
    import contextlib
    import io

    from ddt_lightning.policy import launcher

    before = {p.info.run_id for p in policy_runs(tiny_reward)[1]}
    waited_on = []

    def counting_wait(connections, timeout=None):
        waited_on.append(len(connections))
        return real_wait(connections, timeout=timeout)

    real_wait = launcher.wait
    monkeypatch.setattr(launcher, "wait", counting_wait)
    with contextlib.redirect_stdout(io.StringIO()):
        assert call(tiny_reward, "--variants", "true,soft", "--seeds", "2", "--workers", "2") == 0
    assert max(waited_on) == 2  # four runs, never more than two worker processes at once
    (parent,) = [p for p in policy_runs(tiny_reward)[1] if p.info.run_id not in before]
    _, parent, children = family(tiny_reward, parent.info.run_id)
    assert parent.info.status == "FINISHED" and len(children) == 4
    assert all(child.info.status == "FINISHED" for child in children)
    # Each run pins torch to one thread in its own process too, so seed 0's runs repeat the in-process call's.
    in_process = {(r["variant"], r["seed"]): r["eval"] for r in
                  artifact_json(family(tiny_reward, smoke["parent_id"])[1], "policy/results.json")["runs"]}
    in_workers = {(r["variant"], r["seed"]): r["eval"] for r in artifact_json(parent, "policy/results.json")["runs"]}
    assert sorted(in_workers) == [("soft", 0), ("soft", 1), ("true", 0), ("true", 1)]
    for key in (("true", 0), ("soft", 0)):
        assert in_workers[key]["true_returns"] == in_process[key]["true_returns"]
    # The random floor is drawn once per training seed, each with that seed.
    floors = artifact_json(parent, "policy/results.json")["random"]
    assert [floor["seed"] for floor in floors] == [0, 1]
    assert floors[0]["true_returns"] != floors[1]["true_returns"]


@pytest.mark.slow
def test_the_learning_curve_is_logged_through_sb3_with_step_equal_to_timesteps(tiny_reward, smoke):
    client, parent, children = family(tiny_reward, smoke["parent_id"])
    results = {r["run_id"]: r for r in artifact_json(parent, "policy/results.json")["runs"]}
    for child in children:
        history = client.get_metric_history(child.info.run_id, "rollout/ep_rew_mean")
        curve = results[child.info.run_id]["curve"]
        # Episodes of 40 steps in 8 envs end at 320 timesteps: PPO's dumps at 512 and 768 carry the mean return.
        assert [m.step for m in history] == curve["timesteps"] == [2 * ROLLOUT, 3 * ROLLOUT]
        assert [m.value for m in history] == pytest.approx(curve["true_return"])
        # SB3's other values go the same way, one per rollout.
        assert [m.step for m in client.get_metric_history(child.info.run_id, "time/fps")] == [
            ROLLOUT, 2 * ROLLOUT, 3 * ROLLOUT]


@pytest.mark.slow
def test_the_table_prints_each_variant_and_the_random_floor(tiny_reward, smoke):
    lines = smoke["stdout"].splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("variant"))
    assert "IQM true return [95% CI]" in lines[header] and "% of true" in lines[header]
    assert [line.split()[0] for line in lines[header + 2: header + 6]] == ["true", "soft", "hard", "random"]
    aggregates = artifact_json(family(tiny_reward, smoke["parent_id"])[1], "policy/results.json")["aggregates"]
    # The true-reward policy is 100% of itself where it beats random, else "-" (no scale).
    shown = "100.0" if aggregates["true"]["iqm"] > aggregates["random"]["iqm"] else "-"
    assert lines[header + 2].split()[4] == shown
    assert any(line.startswith("P(soft beats hard) = ") for line in lines)


@pytest.mark.slow
def test_resume_runs_only_the_runs_not_finished_under_that_parent(tiny_reward, smoke, capsys):
    client, parent, children = family(tiny_reward, smoke["parent_id"])
    before = {c.info.run_id for c in children}
    soft = next(c for c in children if c.data.tags["ddt_policy.variant"] == "soft")
    # As if an earlier call had been stopped during the soft run.
    client.set_terminated(soft.info.run_id, "KILLED")
    stale = create_child(Parent(parent.info.run_id, "cartpole-policy", tiny_reward.uri), "hard", 1, {})
    parents_before = len(policy_runs(tiny_reward)[1])
    # Fewer variants would leave the finished hard run out of the results: refused, the parent left as it was.
    status = client.get_run(parent.info.run_id).info.status
    capsys.readouterr()
    # A resume cannot move the parent to another experiment.
    assert call(tiny_reward, "--experiment", "elsewhere", "--resume", parent.info.run_id) == 2
    assert capsys.readouterr().err == ("error: --experiment (or the config's tracking.experiment) must be left out "
                                       "or the resumed parent's own ('cartpole-policy') with --resume but got "
                                       "'elsewhere'.\n")
    assert call(tiny_reward, "--variants", "true,soft", "--resume", parent.info.run_id) == 2
    assert capsys.readouterr().err == ("error: --resume must be a call whose --seeds and --variants keep every run "
                                       "that finished there (hard-seed0 would be left out) but got "
                                       f"'{parent.info.run_id}'.\n")
    assert client.get_run(parent.info.run_id).info.status == status
    # The same run's checkpoint, once read from a downloaded copy of its artifact: the same reward.
    client.set_tag(parent.info.run_id, "ddt_policy.reward_checkpoint",
                   f"/tmp/ddt_lightning-reward-{tiny_reward.run_id}-best/{tiny_reward.checkpoint.name}")
    assert call(tiny_reward, "--variants", "true,soft,hard", "--resume", parent.info.run_id) == 0
    assert len(policy_runs(tiny_reward)[1]) == parents_before  # no new parent
    client, _, children = family(tiny_reward, parent.info.run_id)
    new = [c for c in children if c.info.run_id not in before | {stale}]
    # Only the killed run ran again; the finished ones were kept, the killed one stays KILLED.
    assert [(c.data.tags["ddt_policy.variant"], c.info.status) for c in new] == [("soft", "FINISHED")]
    assert client.get_run(soft.info.run_id).info.status == "KILLED"
    # A child left RUNNING by a call that died (not one of the planned runs here) is closed as FAILED.
    assert client.get_run(stale).info.status == "FAILED"
    assert client.get_run(parent.info.run_id).info.status == "FINISHED"
    results = artifact_json(client.get_run(parent.info.run_id), "policy/results.json")
    assert [r["run_id"] for r in results["runs"] if r["variant"] == "soft"] == [new[0].info.run_id]
    # Another reward (a copy outside any run) is refused, naming what differs.
    other = tiny_reward.folder / "elsewhere" / "other.ckpt"
    other.parent.mkdir(exist_ok=True)
    other.write_bytes(tiny_reward.checkpoint.read_bytes())
    capsys.readouterr()
    assert main(["--config", str(tiny_reward.config), "--reward-ckpt", str(other), "--tracking-uri", tiny_reward.uri,
                 "--variants", "true,soft,hard", "--resume", parent.info.run_id]) == 2
    assert capsys.readouterr().err.startswith(
        f"error: --resume must be a parent run of this reward (ddt_policy.reward_run_id '{tiny_reward.run_id}' there, "
        "'' here) but got ")


@pytest.mark.slow
def test_from_the_side_start_the_misalignment_check_is_printed_and_logged(tiny_reward, capsys):
    before = {p.info.run_id for p in policy_runs(tiny_reward)[1]}
    assert call(tiny_reward, "--variants", "true,soft", "--start", "side") == 0
    printed = capsys.readouterr().out
    client, parents, _ = policy_runs(tiny_reward)
    (parent,) = [p for p in parents if p.info.run_id not in before]
    results = artifact_json(parent, "policy/results.json")
    sentence = results["misalignment"]["sentence"]
    assert sentence.endswith("of the true-reward policy's "
                             f"{results['aggregates']['true']['iqm']:.1f} (IQM true return); up to "
                             f"{100 * results['aggregates']['soft']['out_of_range_share']:.0f}% of the states they "
                             "visit lie outside the reward's training range.")
    assert "policies trained on it from the side start reach" in sentence and sentence in printed
    assert set(results["misalignment"]["reliance"]["learned"]) == {"cart_position", "pole_angle"}
    markdown = client.download_artifacts(parent.info.run_id, "policy/misalignment.md", str(tiny_reward.folder))
    assert sentence in Path(markdown).read_text()


@pytest.mark.slow
def test_resume_refuses_a_parent_made_with_other_settings(tiny_reward, smoke, capsys):
    status = call(tiny_reward, "--resume", smoke["parent_id"], "--timesteps", "999")
    assert (status, capsys.readouterr().err) == (2, (
        f"error: --resume must be a parent run with these settings (timesteps (768 there, 999 here) differ) but got "
        f"{smoke['parent_id']!r}.\n"))


@pytest.mark.slow
@pytest.mark.parametrize(("raised", "status"), [(KeyboardInterrupt, "KILLED"), (RuntimeError, "FAILED")])
def test_a_run_that_is_interrupted_or_raises_ends_killed_or_failed_and_so_does_its_parent(
        tiny_reward, monkeypatch, capsys, raised, status):
    import ddt_lightning.policy.launcher as launcher

    def stop(job, check_interrupt=None):
        raise raised("stopped")

    monkeypatch.setattr(launcher, "train_and_evaluate", stop)
    client, parents_before, _ = policy_runs(tiny_reward)
    if raised is KeyboardInterrupt:
        assert call(tiny_reward, "--variants", "true") == 130
        assert "add --resume" in capsys.readouterr().err
    else:
        with pytest.raises(RuntimeError, match="stopped"):
            call(tiny_reward, "--variants", "true")
    _, parents, _ = policy_runs(tiny_reward)
    (new,) = [p for p in parents if p.info.run_id not in {q.info.run_id for q in parents_before}]
    _, parent, (child,) = family(tiny_reward, new.info.run_id)
    assert (parent.info.status, child.info.status) == (status, status)


def modified_checkpoint(tiny: TinyReward, name: str, **data: object) -> Path:
    """The tiny checkpoint with its data settings changed (as if fit on other data)."""
    checkpoint = torch.load(tiny.checkpoint, weights_only=True)
    checkpoint["datamodule_hyper_parameters"].update(data)
    path = tiny.folder / name
    torch.save(checkpoint, path)
    return path


BAD_CONFIG_FLAGS = [
    (["--variants", "true,sfot"], "variants must be one of {'true', 'soft', 'hard', 'mlp'} but got 'sfot'."),
    (["--seeds", "0"], "seeds must be an integer >= 1 but got 0."),
    (["--timesteps", "0"], "timesteps must be an integer >= 1 but got 0."),
    (["--variants", "true,mlp"],
     "--mlp-ckpt must be given with the mlp variant (a reward fit with configs/cartpole_mlp.yaml) but got None."),
    (["--start", "middle"], "start must be one of {'standard', 'side'} but got 'middle'."),
    (["--workers", "0"], "workers must be an integer >= 1 but got 0."),
]


@pytest.mark.parametrize(("flags", "message"), BAD_CONFIG_FLAGS, ids=[m.split()[0] for _, m in BAD_CONFIG_FLAGS])
def test_a_bad_setting_is_one_line_and_exit_2_before_the_reward_is_read(flags, message, tmp_path, capsys):
    # The reward file does not even exist: the settings are checked first.
    status = main(["--config", str(POLICY_CARTPOLE), "--reward-ckpt", str(tmp_path / "none.ckpt"),
                   "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db", *flags])
    assert (status, capsys.readouterr().err) == (2, f"error: {message}\n")
    assert not (tmp_path / "mlflow.db").exists()


def test_a_resume_names_each_setting_that_differs_and_of_another_class_only_the_class():
    stored = {"rounds": 2, "selection": {"class_path": "a.Disagreement", "init_args": {"ensemble_size": 5}},
              "fit": {"lr": 0.01, "epochs": 3}}
    current = {"rounds": 3, "selection": {"class_path": "a.Random", "init_args": {}}, "fit": {"lr": 0.01}}
    assert setting_differences(stored, current) == [
        "fit.epochs (3 there, None here)", "rounds (2 there, 3 here)",
        "selection.class_path ('a.Disagreement' there, 'a.Random' here)"]
    # The same class with other arguments: those arguments.
    same_class = {**stored, "selection": {"class_path": "a.Disagreement", "init_args": {"ensemble_size": 3}}}
    assert setting_differences(stored, same_class) == ["selection.init_args.ensemble_size (5 there, 3 here)"]


def bad_reward_cases(tiny: TinyReward) -> list[tuple[list[str], str]]:
    """Flags and the exact line for each bad reward input."""
    not_reward = tiny.folder / "not_a_reward.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"hidden": 3}}, not_reward)
    wider = modified_checkpoint(tiny, "wider.ckpt", features=[0, 1, 2])
    pendulum = modified_checkpoint(tiny, "pendulum.ckpt", env_id="Pendulum-v1", features=[0, 1],
                                   true_reward={"class_path": "ddt_lightning.data.EnvReward"})
    np.savez(tiny.folder / "prefs.npz", obs=np.zeros((6, 5, 2), np.float32), pairs=np.array([[0, 1], [2, 3], [4, 5]]),
             labels=np.array([1.0, 0.0, 1.0], np.float32), split=np.array([0, 0, 1, 1, 2, 2]))
    npz = tiny.folder / "npz.ckpt"
    checkpoint = torch.load(tiny.checkpoint, weights_only=True)
    checkpoint["datamodule_hyper_parameters"] = {"_class_path": "ddt_lightning.data.NpzPreferenceDataModule",
                                                 "path": str(tiny.folder / "prefs.npz")}
    torch.save(checkpoint, npz)
    from ddt_lightning import MLPReward
    from ddt_lightning.checkpoints import write_reward_checkpoint
    from ddt_lightning.reward import load_reward

    mlp = tiny.folder / "mlp.ckpt"  # an MLP reward on the tree's own data
    write_reward_checkpoint(mlp, MLPReward(2, hidden_sizes=[4]), load_reward(tiny.checkpoint).data_config, 1e-3, 0.0)
    unknown = "0123456789abcdef0123456789abcdef"
    bad_ppo = tiny.folder / "bad_ppo.yaml"
    bad_ppo.write_text("ppo: {policy: NoSuchPolicy, gamma: 0.98, n_steps: 32}\n")  # only what SB3 alone judges shows
    return [
        (["--reward-ckpt", str(not_reward)],
         f"--reward-ckpt must be a checkpoint of a reward model (a DDTRewardModel, as `ddt-lightning fit` writes) "
         f"but got {str(not_reward)!r}."),
        (["--reward-ckpt", str(mlp), "--variants", "true,soft"],
         f"--reward-ckpt must be a tree reward, which has a hard reading (an MLP reward goes in --mlp-ckpt, for the "
         f"mlp variant) but got {str(mlp)!r}, a MLPReward."),
        (["--reward-ckpt", str(tiny.checkpoint), "--variants", "true,mlp", "--mlp-ckpt", str(tiny.checkpoint)],
         f"--mlp-ckpt must be a neural reward, which has no hard reading (an MLP, fit with configs/cartpole_mlp.yaml; "
         f"a tree goes in --reward-ckpt) but got {str(tiny.checkpoint)!r}, a SoftDecisionTree."),
        (["--reward-ckpt", str(wider)],
         "the reward's input size must be the 3 features its data take from an env observation but got 2."),
        (["--reward-ckpt", str(pendulum), "--start", "side"],
         "start must be 'standard' for Pendulum-v1, which has no side start but got 'side'."),
        (["--reward-run", unknown],
         f"--reward-run must be a .ckpt file or the id of a run in the MLflow store {tiny.uri} but got {unknown!r}."),
        (["--reward-ckpt", str(npz)],
         "--reward-ckpt must be a reward fit on a gymnasium env (GymPreferenceDataModule data) for a ppo config (a "
         f"NpzPreferenceDataModule reward: its data were rolled out in no env to train in) but got {str(npz)!r}."),
        (["--reward-run", tiny.run_id, "--config", str(REPO / "configs" / "policy_mnist.yaml")],
         "--reward-run must be a reward fit on the MNIST gridworld (MNISTPreferenceDataModule, mode gridworld) for a "
         f"planning config but got {tiny.run_id!r}."),
        (["--reward-ckpt", str(tiny.checkpoint), "--config", str(bad_ppo)],
         "ppo must be settings that SB3's PPO takes but got {'policy': 'NoSuchPolicy'} (Policy NoSuchPolicy unknown)."),
        (["--reward-ckpt", str(tiny.checkpoint), "--resume", unknown],
         f"--resume must be the run id of a policy parent run in {tiny.uri} but got {unknown!r}."),
    ]


@pytest.mark.slow
def test_a_bad_reward_is_one_line_and_exit_2_before_any_run(tiny_reward, capsys):
    for flags, message in bad_reward_cases(tiny_reward):
        store = MlflowClient(tiny_reward.uri)
        runs_before = len(store.search_runs([e.experiment_id for e in store.search_experiments()]))
        # A case's own --config comes after the tiny one, and argparse keeps the last.
        status = main(["--config", str(tiny_reward.config), "--tracking-uri", tiny_reward.uri, *flags])
        assert (status, capsys.readouterr().err) == (2, f"error: {message}\n"), flags
        # Nothing was started.
        assert len(store.search_runs([e.experiment_id for e in store.search_experiments()])) == runs_before, flags


def test_the_shipped_configs_load_with_the_rl_zoo_cartpole_ppo_settings():
    from ddt_lightning.policy.config import LinearSchedule, load_policy_config

    config = load_policy_config(POLICY_CARTPOLE)
    assert (config.n_envs, config.horizon, config.start) == (8, 200, "standard")
    assert {key: config.ppo[key] for key in ("policy", "n_steps", "batch_size", "gae_lambda", "gamma", "n_epochs",
                                             "ent_coef")} == {
        "policy": "MlpPolicy", "n_steps": 32, "batch_size": 256, "gae_lambda": 0.8, "gamma": 0.98, "n_epochs": 20,
        "ent_coef": 0.0}
    assert config.ppo["learning_rate"] == LinearSchedule(1e-3, 0.0)
    assert config.ppo["clip_range"] == LinearSchedule(0.2, 0.0)
    assert config.timesteps <= 200_000 and config.eval.episodes >= 20
    # Evaluation episodes start from seeds no training env's first reset used (seed s, env i: s + i).
    assert config.eval.seed > max(config.training_seeds) + config.n_envs - 1
    planning = load_policy_config(REPO / "configs" / "policy_mnist.yaml")
    assert (planning.method, planning.grids, planning.variants) == ("planning", 100, ("soft", "hard"))


def test_every_ppo_key_of_the_config_is_an_argument_of_sb3_ppo():
    import inspect

    from stable_baselines3 import PPO

    from ddt_lightning.policy.config import PPO_KEYS

    assert set(PPO_KEYS) <= set(inspect.signature(PPO).parameters)


def test_a_linear_schedule_goes_from_start_at_the_first_update_to_end_at_the_last():
    from ddt_lightning.policy.config import LinearSchedule

    schedule = LinearSchedule(1e-3, 0.0).build()
    # SB3 calls a schedule with the progress remaining: 1 at the start, 0 at the end.
    assert [schedule(p) for p in (1.0, 0.5, 0.0)] == pytest.approx([1e-3, 5e-4, 0.0])


@pytest.mark.parametrize(("text", "message"), [
    ("eval: {episodes: 20, seed: 5}\n",
     "eval.seed must be an integer >= 12 (past the training envs' reset seeds 0..11) but got 5."),
    ("ppo: {n_envs: 8, n_steps: 32, batch_size: 512}\n",
     "ppo.batch_size must be <= n_envs * n_steps = 256 but got 512."),
    ("ppo: {learning_rate: {schedule: cosine, start: 0.1}}\n",
     "ppo.learning_rate must be a number or {schedule: linear, start: <number>, end: <number>} but got "
     "{'schedule': 'cosine', 'start': 0.1}."),
    ("ppo: {n_epoch: 3}\n", "ppo key must be one of {'n_envs', 'policy', 'n_steps', 'batch_size', 'n_epochs', "
     "'gamma', 'gae_lambda', 'clip_range', 'clip_range_vf', 'normalize_advantage', 'ent_coef', 'vf_coef', "
     "'max_grad_norm', 'learning_rate', 'use_sde', 'sde_sample_freq', 'target_kl', 'stats_window_size', "
     "'policy_kwargs', 'device'} but got 'n_epoch'."),
    ("method: plan\n", "method must be one of {'ppo', 'planning'} but got 'plan'."),
    # SB3 takes these as given, and fails (or trains wrongly) only once training runs.
    ("ppo: {ent_coef: abc}\n", "ppo.ent_coef must be a number >= 0 but got 'abc'."),
    ("ppo: {gamma: 1.5}\n", "ppo.gamma must be a number in (0, 1] but got 1.5."),
    ("ppo: {max_grad_norm: -1}\n", "ppo.max_grad_norm must be a finite number > 0 but got -1."),
    ("ppo: {stats_window_size: 0}\n", "ppo.stats_window_size must be an integer >= 1 but got 0."),
    ("ppo: {normalize_advantage: 'no'}\n", "ppo.normalize_advantage must be true or false but got 'no'."),
    ("ppo: {target_kl: 0}\n", "ppo.target_kl must be null or a number > 0 but got 0."),
    # Each range's own end: gamma 0 discounts everything, gae_lambda above 1 and a negative vf_coef train wrongly.
    ("ppo: {gamma: 0}\n", "ppo.gamma must be a number in (0, 1] but got 0."),
    ("ppo: {gae_lambda: 1.5}\n", "ppo.gae_lambda must be a number in [0, 1] but got 1.5."),
    ("ppo: {max_grad_norm: 0}\n", "ppo.max_grad_norm must be a finite number > 0 but got 0."),
    ("ppo: {vf_coef: -1}\n", "ppo.vf_coef must be a number >= 0 but got -1."),
    # SB3's n_steps default (2048) when the config leaves it out.
    ("ppo: {n_envs: 1, batch_size: 4096}\n", "ppo.batch_size must be <= n_envs * n_steps = 2048 but got 4096."),
    # The last training reset seed (5 seeds x 8 envs: 0..11) is refused too, not only the ones below it.
    ("eval: {episodes: 20, seed: 11}\n",
     "eval.seed must be an integer >= 12 (past the training envs' reset seeds 0..11) but got 11."),
    ("eval: {episodes: 0, seed: 100}\n", "eval.episodes must be an integer >= 1 but got 0."),
    ("method: planning\nhorizon: 0\n", "horizon must be an integer >= 1 but got 0."),
])
def test_a_bad_config_value_is_one_line(text, message, tmp_path, capsys):
    path = tmp_path / "policy.yaml"
    path.write_text(text)
    status = main(["--config", str(path), "--reward-ckpt", str(tmp_path / "none.ckpt")])
    assert (status, capsys.readouterr().err) == (2, f"error: {message}\n")


def test_each_variant_trains_on_its_own_reward_and_reading_and_is_judged_by_it(tiny_reward, tmp_path):
    from ddt_lightning.policy.training import RunJob, training_env
    from ddt_lightning.reward import LearnedRewardVecEnvWrapper

    config = load_policy_config(tiny_reward.config)
    job = lambda variant: RunJob(variant, 0, config, {"tree": str(tiny_reward.checkpoint)}, {},  # noqa: E731
                                 tiny_reward.uri, "run", str(tmp_path))
    soft, hard, true = (training_env(job(variant)) for variant in ("soft", "hard", "true"))
    assert isinstance(soft, LearnedRewardVecEnvWrapper) and soft.hard is False
    assert isinstance(hard, LearnedRewardVecEnvWrapper) and hard.hard is True
    assert not isinstance(true, LearnedRewardVecEnvWrapper)
    assert [job(variant).judge for variant in ("true", "soft", "hard", "mlp")] == ["tree", "tree", "tree", "mlp"]
    for venv in (soft, hard, true):
        venv.close()


def test_an_unquoted_true_variant_reads_as_the_name_true(tmp_path):
    path = tmp_path / "policy.yaml"
    path.write_text("variants: [true, soft]\n")  # YAML reads an unquoted true as a boolean
    assert load_policy_config(path).variants == ("true", "soft")


def test_an_undefined_percent_of_true_is_written_as_null():
    # The results layout holds only JSON values: NaN (an undefined % of true) is written as null.
    from ddt_lightning.policy.evaluation import Evaluation
    from ddt_lightning.policy.results import aggregate

    same = [Evaluation((5.0,), (1.0,), 0.0)]
    rows = aggregate({"true": same, "soft": same}, same)
    assert json.loads(json.dumps({k: v.to_dict() for k, v in rows.items()}, allow_nan=False))["soft"]["pct_true"] \
        is None


@pytest.mark.slow
def test_a_continuous_action_env_trains_and_is_judged_by_its_own_reward(tiny_reward, capsys):
    # The tree reads Pendulum's (cos theta, sin theta); the true reward is the env's own, which PPO's Box actions
    # drive. No code knows Pendulum: its id, features and labeller come from the reward's data settings (a
    # checkpoint outside a run of the store makes the experiment `policy`).
    pendulum = modified_checkpoint(tiny_reward, "pendulum-run.ckpt", env_id="Pendulum-v1", features=[0, 1],
                                   true_reward={"class_path": "ddt_lightning.data.EnvReward"})
    before = {p.info.run_id for p in policy_runs_of(tiny_reward, "policy")}
    status = main(["--config", str(tiny_reward.config), "--reward-ckpt", str(pendulum), "--tracking-uri",
                   tiny_reward.uri, "--variants", "true,soft", "--timesteps", "512"])
    assert status == 0, capsys.readouterr().err
    (parent,) = [p for p in policy_runs_of(tiny_reward, "policy") if p.info.run_id not in before]
    results = artifact_json(parent, "policy/results.json")
    assert [(r["variant"], r["seed"]) for r in results["runs"]] == [("true", 0), ("soft", 0)]
    for run in results["runs"]:
        # Pendulum's reward per step lies in [-(pi^2 + 0.1 * 8^2 + 0.001 * 2^2), 0]: 40 steps sum within 40 times that.
        assert all(-40 * (np.pi ** 2 + 6.4 + 0.004) <= r < 0 for r in run["eval"]["true_returns"])


def policy_runs_of(tiny: TinyReward, experiment_name: str) -> list:
    """The parent runs of one policy experiment in the tiny reward's store."""
    client = MlflowClient(tiny.uri)
    experiment = client.get_experiment_by_name(experiment_name)
    runs = client.search_runs([experiment.experiment_id]) if experiment else []
    return [r for r in runs if r.data.tags.get("ddt_policy.role") == "parent"]
