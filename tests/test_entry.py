"""The ``ddt-lightning`` command: it lists its subcommands at once, and each listed subcommand exists."""

import inspect
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from conftest import REPO
from ddt_lightning import entry
from ddt_lightning.checks import ConfigError
from ddt_lightning.entry import COMMANDS, Command

HEAVY = {"torch", "lightning", "lightning_fabric", "pytorch_lightning"}


def imported_modules(importtime_stderr: str) -> set[str]:
    """Module names in ``python -X importtime`` output (lines ``import time: self | cumulative | name``)."""
    names = set()
    for line in importtime_stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            names.add(line.rsplit("|", 1)[1].strip())
    return names


def test_help_lists_every_command_without_importing_torch_or_lightning():
    result = subprocess.run([sys.executable, "-X", "importtime", "-m", "ddt_lightning", "--help"],
                            capture_output=True, text=True, timeout=120, cwd=REPO)
    assert result.returncode == 0, result.stderr[-2000:]
    modules = imported_modules(result.stderr)
    # The import log is read right: it holds the entry point itself.
    assert "ddt_lightning.entry" in modules
    # Neither torch nor Lightning, nor any of their submodules, was imported.
    assert not {name for name in modules if name.split(".")[0] in HEAVY}
    lines = result.stdout.splitlines()
    for name, command in COMMANDS.items():
        assert f"  {name.ljust(max(map(len, COMMANDS)))}  {command.summary}" in lines
    assert "Run `ddt-lightning <command> --help` for a command's options." in lines


@pytest.mark.parametrize("argv", [[], ["-h"], ["--help"]])
def test_no_command_and_help_print_the_overview(argv, capsys):
    assert entry.run(argv) == 0
    assert capsys.readouterr().out == entry.overview() + "\n"


@pytest.mark.parametrize("flag", ["-V", "--version"])
def test_version_prints_the_project_version(flag, capsys):
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert entry.run([flag]) == 0
    assert capsys.readouterr().out == f"ddt-lightning {project['version']}\n"


def test_the_console_script_is_the_entry_point():
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"ddt-lightning": "ddt_lightning.entry:main"}


def test_an_unknown_command_fails_in_one_line_with_status_2(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["ddt-lightning", "fitt"])
    with pytest.raises(SystemExit) as exit_info:
        entry.main()
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == (
        "error: command must be one of {'fit', 'validate', 'test', 'predict', 'explain', 'sweep', 'policy', 'online', 'distill', 'label', 'ui'} but got 'fitt'.\n")


@pytest.mark.parametrize(("argv", "expected"), [
    (["explain"], "error: --ckpt must be given but got none."),
    (["policy", "--config", "x.yaml", "--reward-ckpt", "y.ckpt", "--seeds", "two"],
     "error: --seeds must be an integer but got 'two'."),
    (["sweep", "--config", "x.yaml", "--top", "ten"], "error: --top must be an integer but got 'ten'."),
    (["label", "--store", "x.sqlite", "--port", "http"], "error: --port must be an integer but got 'http'."),
    (["label", "--store", "x.sqlite", "--port"], "error: --port must be followed by a value but got none."),
    (["policy", "--config", "x.yaml"], "error: one of --reward-ckpt, --reward-run must be given but got none."),
    (["policy", "--config", "x.yaml", "--reward-ckpt", "y.ckpt", "--reward-run", "abc"],
     "error: --reward-run must be left out with --reward-ckpt (one or the other) but got both."),
    (["explain", "--ckpt", "y.ckpt", "--colour"],
     "error: every argument must be one this command takes (--help lists them) but got --colour."),
])
def test_a_refused_flag_is_one_error_line_without_the_usage_block(argv, expected, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["ddt-lightning", *argv])
    with pytest.raises(SystemExit) as exit_info:
        entry.main()
    assert (exit_info.value.code, capsys.readouterr().err) == (2, expected + "\n")


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_listed_command_resolves_to_a_function_of_its_arguments(name):
    function = COMMANDS[name].load()
    # Each takes the argument list as its one required parameter.
    required = [p for p in inspect.signature(function).parameters.values() if p.default is inspect.Parameter.empty]
    assert callable(function) and len(required) <= 1


@pytest.mark.parametrize(("argv", "expected"), [
    (["fit", "--help"], "--test_after_fit"),
    (["explain", "--help"], "--ckpt"),
    (["sweep", "--help"], "--config"),
    (["policy", "--help"], "--reward-ckpt"),
    (["distill", "--help"], "--teacher-ckpt"),
])
def test_a_command_help_comes_from_its_own_parser(argv, expected, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["ddt-lightning", *argv])
    with pytest.raises(SystemExit) as exit_info:
        entry.main()
    assert exit_info.value.code == 0
    assert expected in capsys.readouterr().out


def raise_wrapped_config_error(argv: list[str]) -> int:
    """A stand-in command whose ConfigError arrives wrapped, as jsonargparse wraps errors while instantiating."""
    try:
        raise ConfigError(f"depth must be an integer >= 1 but got {argv[0]!r}.")
    except ConfigError as error:
        raise RuntimeError("instantiation failed") from error


def raise_bug(argv: list[str]) -> int:
    """A stand-in command with a bug."""
    raise KeyError(argv[0])


def test_a_config_error_prints_one_error_line_and_exits_2(monkeypatch, capsys):
    monkeypatch.setitem(COMMANDS, "boom", Command("fails", "test_entry:raise_wrapped_config_error"))
    monkeypatch.setattr(sys, "argv", ["ddt-lightning", "boom", "0"])
    with pytest.raises(SystemExit) as exit_info:
        entry.main()
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == "error: depth must be an integer >= 1 but got '0'.\n"


def test_any_other_error_keeps_its_traceback(monkeypatch):
    monkeypatch.setitem(COMMANDS, "boom", Command("fails", "test_entry:raise_bug"))
    monkeypatch.setattr(sys, "argv", ["ddt-lightning", "boom", "x"])
    with pytest.raises(KeyError, match="x"):
        entry.main()


@pytest.mark.slow
def test_the_package_imports_its_names_on_first_use_and_the_env_maker_registers_the_package_envs():
    code = (
        "import sys, gymnasium as gym, ddt_lightning\n"
        "print(sorted(m for m in ('torch', 'lightning') if m in sys.modules))\n"
        "print(ddt_lightning.SoftDecisionTree is __import__('ddt_lightning.tree').tree.SoftDecisionTree)\n"
        "print(issubclass(ddt_lightning.SoftDecisionTree, ddt_lightning.RewardNet))\n"
        "print('lightning' in sys.modules)\n"
        "from ddt_lightning.envs.gym_envs import make_env\n"
        "print(gym.spec('ddt_lightning/MNISTGridworld-v0').entry_point)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.splitlines() == [
        "[]", "True", "True", "False", "ddt_lightning.envs.mnist_gridworld:MNISTGridworldEnv"]


def test_the_package_offers_its_public_names():
    import ddt_lightning
    from ddt_lightning.module import DDTRewardModel
    from ddt_lightning.preference import bradley_terry_loss, preference_accuracy
    from ddt_lightning.reward_nets import RewardNet

    assert ddt_lightning.DDTRewardModel is DDTRewardModel
    assert ddt_lightning.RewardNet is RewardNet
    assert ddt_lightning.bradley_terry_loss is bradley_terry_loss
    assert ddt_lightning.preference_accuracy is preference_accuracy
    assert set(ddt_lightning.__all__) <= set(dir(ddt_lightning))
    with pytest.raises(AttributeError, match="has no attribute 'nothing'"):
        ddt_lightning.nothing  # noqa: B018


def test_dir_lists_the_public_names_before_any_is_imported():
    # A fresh interpreter: no public name has been looked up yet, so each is still only an export.
    code = "import ddt_lightning, sys; print(set(ddt_lightning.__all__) <= set(dir(ddt_lightning)), " \
           "'ddt_lightning.tree' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert result.stdout.split() == ["True", "False"]


def test_a_commands_help_description_is_its_whole_first_paragraph_in_plain_text(capsys):
    from ddt_lightning.label.command import build_parser

    assert entry.help_description("``x``: one\nsentence.\n\nMore.") == "x: one sentence."
    # label's first docstring line ends mid-sentence ("... and the export of"); --help shows the whole sentence.
    assert build_parser().description == (
        "ddt-lightning label: a local page where a person says which of two snippets is better, and the export of "
        "the answers as a .npz that fit (or the next online round) learns from.")


def test_the_console_script_fits_and_explains_the_docs_reward_net_from_the_working_folder(tmp_path):
    from conftest import CARTPOLE, tiny_cli_args

    model_md = (REPO / "docs" / "model.md").read_text()
    snippet = next(block for block in model_md.split("```python\n")[1:] if "class OneHiddenLayerReward" in block)
    (tmp_path / "my_rewards.py").write_text(snippet.split("```")[0])
    script = str(Path(sys.executable).with_name("ddt-lightning"))
    fit = subprocess.run([script, "fit", "--config", CARTPOLE, *tiny_cli_args(max_epochs=1),
                          "--model.reward_net", "my_rewards.OneHiddenLayerReward",
                          "--model.reward_net.init_args.hidden", "8"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert fit.returncode == 0, fit.stderr[-2000:]
    (checkpoint,) = tmp_path.glob("mlruns/cartpole/*/checkpoints/best-*.ckpt")
    explain = [script, "explain", "--ckpt", str(checkpoint), "--no-log", "--out", str(tmp_path / "explain")]
    refused = subprocess.run(explain, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    # A checkpoint's settings import nothing by themselves; --import names the module to trust.
    assert refused.returncode == 2
    assert "name it with --import) but got 'my_rewards.OneHiddenLayerReward'." in refused.stderr
    explained = subprocess.run([*explain, "--import", "my_rewards"], capture_output=True, text=True, timeout=300,
                               cwd=tmp_path)
    assert explained.returncode == 0, explained.stderr[-2000:]
    assert (tmp_path / "explain" / "alignment" / "report.md").is_file()
    # LightningCLI's commands have no --import: the flag that names the class imports its module.
    test = [script, "test", "--config", CARTPOLE, *tiny_cli_args(max_epochs=1), "--ckpt_path", str(checkpoint)]
    refused = subprocess.run(test, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines()[-1] == (
        "error: ckpt_path's model.reward_net.class_path must be a RewardNet subclass whose module is imported (name "
        "it with --model.reward_net my_rewards.OneHiddenLayerReward) but got 'my_rewards.OneHiddenLayerReward'.")
    tested = subprocess.run([*test, "--model.reward_net", "my_rewards.OneHiddenLayerReward"], capture_output=True,
                            text=True, timeout=300, cwd=tmp_path)
    assert tested.returncode == 0 and "test/pref_acc" in tested.stdout, tested.stderr[-2000:]
