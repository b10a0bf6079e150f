"""Reading a command's config file: flags over the file's tracking section, plug-in sections checked, and the
modules a class path names imported (the longest one Python can find)."""

import sys

import pytest

from ddt_lightning.checks import ConfigError
from ddt_lightning.config_files import class_config, tracking_settings


def test_the_tracking_flags_win_over_the_config_and_each_falls_back_to_it():
    section = {"uri": "sqlite:///a/mlflow.db", "experiment": "from_file"}
    assert tracking_settings(section, "sqlite:///b/mlflow.db", None).uri == "sqlite:///b/mlflow.db"
    assert tracking_settings(section, "sqlite:///b/mlflow.db", None).experiment == "from_file"
    assert tracking_settings(section, None, "from_flag").experiment == "from_flag"
    assert tracking_settings(section, None, "from_flag").uri == "sqlite:///a/mlflow.db"
    assert tracking_settings(None, None, None).uri is None


@pytest.mark.parametrize("value", [{"class_path": "a.B", "init_args": [1]}, {"init_args": {}}, "a.B"])
def test_a_plug_in_section_must_be_a_class_path_and_init_args_mapping(value):
    with pytest.raises(ConfigError, match=r"^data must be a \{class_path, init_args\} mapping but got "):
        class_config(value, "data")


def test_a_class_path_imports_its_module_not_only_the_package(tmp_path, monkeypatch):
    package = tmp_path / "userpkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "rewards.py").write_text("class MyReward:\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in ("userpkg", "userpkg.rewards"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    config = class_config({"class_path": "userpkg.rewards.MyReward"}, "data")
    assert config == {"class_path": "userpkg.rewards.MyReward", "init_args": {}}
    assert "userpkg.rewards" in sys.modules
