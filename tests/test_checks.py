"""The argument checks' boundaries: what each accepts and the one line it refuses the rest with."""

import math
import os

import pytest
import torch

from ddt_lightning.checks import ConfigError, require_finite, require_non_negative, require_positive, \
    require_writable_folder


@pytest.mark.parametrize("value", [1e-9, 3, 0.5])
def test_a_positive_finite_number_is_accepted(value):
    require_positive(value, "lr")


@pytest.mark.parametrize("value", [0, -1.0, math.inf, math.nan, True, "0.1"])
def test_zero_infinity_nan_a_bool_and_text_are_not_positive_numbers(value):
    with pytest.raises(ConfigError, match=rf"^lr must be a finite number > 0 but got {re_repr(value)}\.$"):
        require_positive(value, "lr")


@pytest.mark.parametrize("value", [0, 0.0, 2.5])
def test_zero_and_above_are_non_negative(value):
    require_non_negative(value, "weight_decay")


@pytest.mark.parametrize("value", [-0.1, math.inf, math.nan, True, None])
def test_a_negative_an_infinite_or_a_bool_weight_decay_is_refused(value):
    with pytest.raises(ConfigError, match=rf"^weight_decay must be a number >= 0 but got {re_repr(value)}\.$"):
        require_non_negative(value, "weight_decay")


def test_one_nan_among_finite_values_is_counted():
    require_finite(torch.tensor([1.0, -2.0]), "states")
    with pytest.raises(ConfigError, match=r"^states must be finite \(no NaN or inf\) but got 1 non-finite values\.$"):
        require_finite(torch.tensor([1.0, math.nan, 3.0]), "states")
    # Finite values whose sum overflows are still finite.
    require_finite(torch.tensor([3e38, 3e38]), "states")


def test_a_folder_without_write_permission_is_refused(tmp_path, monkeypatch):
    # Tests may run as root, for whom a read-only folder is still writable: os.access says what a user would meet.
    monkeypatch.setattr(os, "access", lambda path, mode: not mode & os.W_OK)
    with pytest.raises(ConfigError, match=r"^cache_dir must be a folder that can be created and written in but got "
                                          r"'.*' \(no write permission\)\.$"):
        require_writable_folder(tmp_path / "cache", "cache_dir")
    assert (tmp_path / "cache").is_dir()


def re_repr(value: object) -> str:
    """``repr(value)`` as a regular expression."""
    import re

    return re.escape(repr(value))
