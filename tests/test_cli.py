"""``python -m daim_torchrl`` lists what a user can run; logger kinds are validated by name."""

from __future__ import annotations

import pytest

from daim_torchrl.__main__ import main
from daim_torchrl.logging import make_logger
from daim_torchrl.recipe import RECIPES


def test_lists_every_recipe_and_preset(capsys):
    main([])
    out = capsys.readouterr().out
    for name in RECIPES:
        assert name in out
    assert "laptop" in out and "paper" in out
    assert "common_interest_mining" in out and "cooperative_mining" in out


def test_unknown_logger_is_named(tmp_path):
    with pytest.raises(ValueError, match="logger must be one of"):
        make_logger("mlflowish", tmp_path, "x")
