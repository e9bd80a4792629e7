"""Validation in one place: the constructors check, one translation names the recipe key."""

import math

import pytest

from torchrl_bv._checks import check_int, check_real, is_int, is_real
from torchrl_bv.experiment.build import constructor_error


def _one_line(status, err):
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 2 and len(lines) == 1 and "Traceback" not in err, (status, err)
    return lines[0]


@pytest.mark.parametrize(
    "args,line",
    [
        (  # OpenLoopNLL's own check ("None or a positive int"), not a copy in build.py
            ["meta_objective=open_loop", "meta_objective.num_sequences=0"],
            "meta_objective.num_sequences: expected null or an integer >= 1, got 0.",
        ),
        (  # a tracked objective is built (and checked) before the data as well
            ["+val_objectives.h0={_target_:torchrl_bv.meta.OpenLoopNLL,horizon:0}"],
            "val_objectives.h0.horizon: expected an integer >= 1, got 0.",
        ),
        (
            ["+val_objectives.w={_target_:torchrl_bv.meta.WeightedMeanWorst,w:2}"],
            "val_objectives.w.w: expected a number in [0, 1], got 2.",
        ),
        (  # a key build.py never checked
            ["meta_objective=open_loop", "+meta_objective.seed=-1.5"],
            "meta_objective.seed: expected an integer, got -1.5.",
        ),
    ],
)
def test_constructor_checks_before_any_data(cli, tmp_path, args, line):
    status, _, err = cli("train", *args, "hydra.run.dir=run")
    assert line in _one_line(status, err)
    assert not (tmp_path / "run").exists() and not (tmp_path / "cache").exists()


def test_constructor_error_translation():
    node = {"_target_": "pkg.Objective", "w": 1.5, "shift": "min", "sizes": [0]}
    as_config = constructor_error("mo", ValueError("w must be a float in [0, 1], got 1.5"), node)
    assert str(as_config) == "mo.w: expected a number in [0, 1], got 1.5."
    shift = ValueError("shift must be one of 'utopia', 'none', got 'min'")
    assert str(constructor_error("mo", shift, node)) == (
        "mo.shift: expected one of utopia, none, got 'min'."
    )
    # torchrl_bv._checks' wording is taken as it is
    checked = ValueError("w: expected a number in [0, 1], got 1.5")
    assert str(constructor_error("mo", checked, node)) == (
        "mo.w: expected a number in [0, 1], got 1.5."
    )
    # a value the node did not give (derived, or of a nested component): the node is named
    derived = ValueError("w must be a float in [0, 1], got 3.0")
    assert str(constructor_error("mo", derived, node)) == (
        "mo: cannot build 'pkg.Objective' (ValueError: w must be a float in [0, 1], got 3.0)"
    )
    assert str(constructor_error("mo", ValueError("sizes must be ints, got [0]"), node)) == (
        "mo.sizes: expected ints, got [0]."
    )
    assert str(constructor_error("mo", TypeError("bad\n  thing"), node)) == (
        "mo: cannot build 'pkg.Objective' (TypeError: bad thing)"
    )


def test_checks_refuse_bools_and_nan():
    assert not is_int(True) and not is_real(False) and is_real(math.inf)
    with pytest.raises(ValueError, match=r"^n: expected an integer >= 1, got True$"):
        check_int("n", True, low=1)
    with pytest.raises(ValueError, match=r"^n: expected an integer in \[0, 3\], got 4$"):
        check_int("n", 4, low=0, high=3)
    with pytest.raises(ValueError, match=r"^x: expected a number >= 0, got nan$"):
        check_real("x", math.nan, low=0.0)
    assert check_real("x", math.inf, low=0.0) == math.inf  # finite only when asked
    with pytest.raises(ValueError, match=r"^x: expected a finite number >= 0, got inf$"):
        check_real("x", math.inf, low=0.0, finite=True)
