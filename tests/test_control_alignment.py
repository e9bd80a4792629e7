"""Issue #18: which offline objective predicts control (benchmarks/bench_control_alignment.py).

Spearman's rho with ties and its bootstrap CI by hand and against a slow reference, the
alignment of fake run directories (results.json + evaluation.json) with hand-computed rank
correlations and the sign conventions, and the study presets that track every objective.
"""

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import spearmanr

from torchrl_bv.experiment.build import build

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_control_alignment.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_control_alignment", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_spearman_with_ties_by_hand(bench):
    # x ranks 1, 2.5, 2.5, 4; y ranks 1, 3, 2, 4: centred (-1.5, 0, 0, 1.5) and
    # (-1.5, 0.5, -0.5, 1.5), so rho = 4.5 / sqrt(4.5 * 5)
    assert bench.spearman([1, 2, 2, 3], [1, 3, 2, 4]) == pytest.approx(4.5 / math.sqrt(22.5))
    assert bench.spearman([1, 2, 3, 4], [10, 30, 20, 40]) == pytest.approx(0.8)  # 1 - 6*2/60
    assert bench.spearman([4, 3, 2, 1], [1, 2, 3, 4]) == pytest.approx(-1.0)
    assert math.isnan(bench.spearman([1, 1, 1], [1, 2, 3]))  # a constant side
    rng = np.random.default_rng(1)
    x, y = rng.integers(0, 5, 30), rng.integers(0, 5, 30)  # many ties
    assert bench.spearman(x, y) == pytest.approx(spearmanr(x, y).statistic)


def test_bootstrap_is_seeded_and_matches_a_slow_reference(bench):
    x, y = [0.1, 0.5, 0.2, 0.9, 0.7, 0.3], [1.0, 4.0, 1.0, 3.0, 6.0, 2.0]
    a = bench.bootstrap_spearman(x, y, resamples=300, seed=7)
    assert a == bench.bootstrap_spearman(x, y, resamples=300, seed=7)
    assert a != bench.bootstrap_spearman(x, y, resamples=300, seed=8)
    # reference: the same draws, one scipy spearmanr per resample
    idx = np.random.default_rng(7).integers(0, 6, size=(300, 6))
    rhos = []
    for row in idx:
        xs, ys = np.asarray(x)[row], np.asarray(y)[row]
        if len(set(xs)) > 1 and len(set(ys)) > 1:
            rhos.append(spearmanr(xs, ys).statistic)
    assert a["valid"] == len(rhos) and a["n"] == 6 and a["resamples"] == 300
    lo, hi = np.percentile(rhos, [2.5, 97.5])
    assert (a["lo"], a["hi"]) == pytest.approx((lo, hi))
    assert a["rho"] == pytest.approx(spearmanr(x, y).statistic)
    assert a["lo"] <= a["rho"] <= a["hi"]


TRACKED = {
    "h10": {"_target_": "torchrl_bv.meta.OpenLoopNLL", "horizon": 10},
    "w0_raw": {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 0.0, "shift": "none"},
}


def _model(fake_run_factory, path, env, objectives, summary, *, alpha=None, seed=0):
    extra = {"val_objectives": TRACKED}
    if alpha is not None:
        extra["loss"] = {"alpha": alpha}
    run = fake_run_factory(
        path,
        env=env,
        label="SPMO" if alpha is not None else "Mean",
        meta=False,
        seed=seed,
        test={f"meta_objective_{k}": v for k, v in objectives.items()},
        extra_cfg=extra,
    )
    settings = {"env": env, "policy": "cem", "seed": 1000, "max_steps": 400}
    evaluation = {"settings": settings, "summary": summary, "episodes": []}
    (run / "evaluation.json").write_text(json.dumps(evaluation))
    return run


@pytest.fixture
def study(tmp_path, fake_run_factory):
    root = tmp_path / "study"
    # LunarLander: h10 1, 2, 3, 4 (lower is better); return -10, -20, -15, -40
    h10 = (1.0, 2.0, 3.0, 4.0)
    returns = (-10.0, -20.0, -15.0, -40.0)
    distances = (0.5, 0.4, 0.9, 0.9)  # lower is better, one tie
    w0 = (5.0, 1.0, 2.0, 3.0)
    for i in range(4):
        summary = {"return_mean": returns[i], "final_distance_mean": distances[i]}
        objectives = {"h10": h10[i], "w0_raw": w0[i]}
        _model(fake_run_factory, root / "ll" / f"grid/a{i}", "lunar_lander", objectives,
               summary, alpha=i / 4)  # fmt: skip
    # a model whose h10 was non-finite in training (None) and an older evaluation.json
    # without the graded fields: left out of those pairs only
    _model(fake_run_factory, root / "ll" / "methods/mean", "lunar_lander",
           {"h10": None, "w0_raw": 4.0}, {"return_mean": -30.0})  # fmt: skip
    # a yardstick: evaluation.json without results.json, not a model
    yard = root / "ll" / "yardsticks" / "lunar_lander" / "heuristic"
    yard.mkdir(parents=True)
    (yard / "evaluation.json").write_text(json.dumps({"settings": {}, "summary": {}}))
    # predator-prey: captures 3, 1, 2 with h10 1, 2, 3
    for i, (h, c) in enumerate(((1.0, 3.0), (2.0, 1.0), (3.0, 2.0))):
        _model(fake_run_factory, root / "pp" / f"m{i}", "predator_prey", {"h10": h, "w0_raw": h},
               {"capture_rate": c / 4, "captures_mean": c})  # fmt: skip
    return root


def test_alignment_of_fake_runs_by_hand(bench, study):
    record, lines = bench.run([study / "ll", study / "pp"], resamples=200, seed=0)
    ll = record["environments"]["lunar_lander"]
    assert len(ll["models"]) == 5  # the yardstick is not a model
    table = ll["subsets"]["all"]
    assert list(table) == ["h10", "w0_raw"]  # the config's order
    # -h10 ranks 4, 3, 2, 1 and return ranks 4, 2, 3, 1: sum d^2 = 2, rho = 1 - 12/60
    assert table["h10"]["return_mean"]["rho"] == pytest.approx(0.8)
    assert table["h10"]["return_mean"]["n"] == 4  # the model without h10 left out
    # -distance (0.5, 0.4, 0.9, 0.9 negated) ranks 3, 4, 1.5, 1.5: rho = 3.5 / sqrt(5 * 4.5)
    assert table["h10"]["final_distance_mean"]["rho"] == pytest.approx(3.5 / math.sqrt(22.5))
    # w0_raw on all five models: -w0 ranks 1, 5, 4, 3, 2; return ranks 5, 3, 4, 1, 2
    rho = 1 - 6 * (16 + 4 + 0 + 4 + 0) / (5 * 24)
    assert table["w0_raw"]["return_mean"]["rho"] == pytest.approx(rho)
    assert table["w0_raw"]["return_mean"]["n"] == 5
    assert table["w0_raw"]["final_distance_mean"]["n"] == 4  # the older file has none
    assert math.isnan(table["w0_raw"]["final_speed_mean"]["rho"])  # no model has it
    # the fixed-alpha grid alone: the four SPMO runs
    assert table["h10"]["return_mean"] == ll["subsets"]["grid"]["h10"]["return_mean"]
    pp = record["environments"]["predator_prey"]["subsets"]["all"]
    # -h10 ranks 3, 2, 1; captures ranks 3, 1, 2: rho = 1 - 6 * 2 / 24
    assert pp["h10"]["captures_mean"]["rho"] == pytest.approx(0.5)
    assert pp["h10"]["capture_rate"]["rho"] == pytest.approx(0.5)
    assert "grid" not in record["environments"]["predator_prey"]["subsets"]
    text = "\n".join(lines)
    assert "### lunar_lander: all (5 models)" in text
    assert "| h10 | eq. 18 H=10 utopia | +0.80 [" in text
    assert "| w0_raw | eq. 17 w=0 raw |" in text


def test_alignment_command_line_writes_json(study, tmp_path, fake_run_factory):
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(study), "--resamples", "100",
         "--json", str(tmp_path / "a.json")],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    assert "### predator_prey: all (3 models)" in out
    data = json.loads((tmp_path / "a.json").read_text())
    assert data["settings"] == {"resamples": 100, "seed": 0, "confidence": 0.95}
    assert data["scores"]["lunar_lander"]["final_distance_mean"] == -1
    cell = data["environments"]["lunar_lander"]["subsets"]["all"]["h10"]["return_mean"]
    assert cell["rho"] == pytest.approx(0.8) and cell["valid"] <= 100
    speed = data["environments"]["lunar_lander"]["subsets"]["all"]["h10"]["final_speed_mean"]
    assert speed["rho"] is None  # NaN is written as null
    legacy = tmp_path / "legacy"  # a run without tracked objectives (older presets)
    _model(fake_run_factory, legacy / "m", "lunar_lander", {}, {"return_mean": 1.0})
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(legacy)], capture_output=True, text=True, check=True
    ).stdout
    assert "No offline objective" in out
    empty = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "nothing")], capture_output=True, text=True
    )
    assert empty.returncode == 1 and "no model found" in empty.stderr


# ------------------------------------------------------------------ the study presets
EXPECTED = {  # name -> (class, w or horizon, shift)
    "w0": ("WeightedMeanWorst", 0.0, "utopia"),
    "w05": ("WeightedMeanWorst", 0.5, "utopia"),
    "w1": ("WeightedMeanWorst", 1.0, "utopia"),
    "w0_raw": ("WeightedMeanWorst", 0.0, "none"),
    "w05_raw": ("WeightedMeanWorst", 0.5, "none"),
    "w1_raw": ("WeightedMeanWorst", 1.0, "none"),
    "h1": ("OpenLoopNLL", 1, "utopia"),
    "h10": ("OpenLoopNLL", 10, "utopia"),
    "h1_raw": ("OpenLoopNLL", 1, "none"),
    "h10_raw": ("OpenLoopNLL", 10, "none"),
    "err1": ("OpenLoopError", 1, None),
    "err10": ("OpenLoopError", 10, None),
}


@pytest.mark.parametrize("env", ["lunar_lander", "predator_prey"])
def test_control_presets_track_every_offline_objective(compose_train, env):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    cfg = compose_train(f"study={env}_control", return_hydra_config=True)
    parser = OverridesParser.create()
    params = cfg.hydra.sweeper.params
    grid = {k: list(parser.parse_override(f"{k}={v}").sweep_iterator()) for k, v in params.items()}
    assert grid["recipe"] == [f"{env}/{m}" for m in ("mean", "worst", "idmo_mo", "spmo_mo")]
    assert grid["seed"] == [0, 1, 2]
    # the grid over fixed alpha: the same preset with the SPMO recipe (study_control.sh)
    cfg = compose_train(f"study={env}_control", f"recipe={env}/spmo", "loss.alpha=0.25")
    assert cfg.env == env and not cfg.method.meta and cfg.loss.alpha == 0.25
    mo = build("meta_objective", cfg.meta_objective)
    assert type(mo).__name__ == "OpenLoopNLL" and mo.horizon == 10 and mo.shift == "utopia"
    built = {
        name: build(f"val_objectives.{name}", node) for name, node in cfg.val_objectives.items()
    }
    assert list(built) == list(EXPECTED)
    for name, objective in built.items():
        cls, value, shift = EXPECTED[name]
        assert type(objective).__name__ == cls, name
        assert (objective.w if cls == "WeightedMeanWorst" else objective.horizon) == value, name
        assert getattr(objective, "shift", None) == shift, name  # OpenLoopError has none
        if cls != "WeightedMeanWorst":
            assert objective.num_sequences == 256  # the estimate of meta_objective=open_loop


def test_the_scripts_examples(bench):
    import doctest

    result = doctest.testmod(bench)
    assert result.attempted >= 5 and result.failed == 0
