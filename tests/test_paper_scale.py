"""Issue #20, the study at the paper's scale (benchmarks/bench_paper_scale.py).

Hand-built study layouts with known numbers: the paired differences against the grid's
validation-chosen model with their t-intervals, the ranks among the grid, P3 and its cost,
every trend's verdict, the closed-loop columns, a partial study, and the command line on
the directory layout of ``benchmarks/study.sh OUT paper`` with configs composed from the
real presets.
"""

import importlib.util
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from torchrl_bv.report.stats import t_quantile_975

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_paper_scale.py"
SEEDS = (0, 1, 2)
H10 = {"_target_": "torchrl_bv.meta.OpenLoopNLL", "horizon": 10, "num_sequences": 256}
H1 = {"_target_": "torchrl_bv.meta.OpenLoopNLL", "horizon": 1, "num_sequences": 256}


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_paper_scale", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _ci(values):
    """mean, half-width of the 95% t-interval, by hand."""
    n = len(values)
    return statistics.mean(values), t_quantile_975(n - 1) * statistics.stdev(values) / math.sqrt(n)


def _finish(run, epochs=4, seconds=1.0):
    results = json.loads((run / "results.json").read_text())
    results.update(epochs=epochs, train_seconds=seconds)
    (run / "results.json").write_text(json.dumps(results))
    return run


def _evaluation(run, successes, *, method, seed, setting):
    from torchrl_bv.experiment.evaluate import summarise_episodes

    episodes = [
        {
            "episode": i,
            "seed": 1000 + i,
            "return": 10.0 * ok,
            "steps": 100,
            "success": ok,
            "crashed": not ok,
            "out_of_bounds": False,
            "timeout": False,
            "final_distance": 0.5 - 0.5 * ok,
        }
        for i, ok in enumerate(successes)
    ]
    record = {
        "format": 1,
        "method": method,
        "run_seed": seed,
        "setting": setting,
        "settings": {"env": "lunar_lander", "policy": "cem", "seed": 1000, "max_steps": 400},
        "summary": summarise_episodes(episodes),
        "episodes": episodes,
    }
    (run / "evaluation.json").write_text(json.dumps(record))


# Per seed 0, 1, 2: the meta-optimised test objectives, and the trend quantities.
META_W05 = (2.5, 5.0, 2.0)  # against the SPMO grid at w = 0.5, whose choice is alpha 0.3
META_H10 = (22.0, 22.5, 23.0)  # against the SPMO grid at H = 10, whose choice is alpha 0
ALPHA_BAR = {  # (method, setting) -> alpha-bar per seed
    ("SPMO+MO", "w=0"): (0.5, 0.5, 0.5),
    ("SPMO+MO", "w=1"): (0.7, 0.8, 0.75),  # - w=0: 0.2, 0.3, 0.25, CI above 0
    ("IDMO+MO", "w=0"): (0.6, 0.5, 0.5),
    ("IDMO+MO", "w=1"): (0.5, 0.6, 0.5),  # -0.1, 0.1, 0: the CI holds 0
    ("SPMO+MO", "H=1"): (0.8, 0.9, 0.85),
    ("SPMO+MO", "H=10"): (0.6, 0.6, 0.6),  # H=10 - H=1: -0.2, -0.3, -0.25
    ("IDMO+MO", "H=1"): (0.5, 0.5, 0.5),
    ("IDMO+MO", "H=10"): (0.6, 0.7, 0.65),  # 0.1, 0.2, 0.15
}
NLL = {  # H = 10 models: (test nll_mean per seed, test nll_worst per seed)
    "Mean": ((1.0, 1.0, 1.0), (10.0, 11.0, 12.0)),
    "Worst": ((3.0, 3.5, 2.5), (5.0, 5.0, 5.0)),
    "SPMO+MO": ((2.0, 2.0, 2.0), (7.0, 8.0, 7.5)),
    "IDMO+MO": ((0.5, 0.6, 0.4), (7.0, 7.0, 7.0)),  # better on average than Mean: refutes
}


def _grid_val(alpha, seed):
    return (alpha - 0.3) ** 2 + seed  # w = 0.5: lowest at alpha 0.3 for every seed


def _grid_test(alpha, seed):
    return 10 * alpha + seed


def _build(root, fake, bench, *, drop=()):
    """The hand-built study below ``root/paper/lunar_lander``; ``drop``: (cell, what) left out."""
    ll = root / "paper" / "lunar_lander"
    for seed in SEEDS:
        for alpha in bench.GRID_ALPHAS:
            run = fake(
                ll / f"grid/spmo/seed={seed}/alpha={alpha:g}",
                label="SPMO",
                meta=False,
                seed=seed,
                scalars={"val_meta": [_grid_val(alpha, seed)] * 4, "val_h10": [alpha] * 4},
                test={
                    "meta_objective": _grid_test(alpha, seed),
                    "meta_objective_h10": 20.0 + 10 * alpha,
                },
                extra_cfg={"loss": {"alpha": alpha}, "val_objectives": {"h10": H10}},
            )
            _finish(run, seconds=1.0)
            if ("grid", (seed, alpha)) in drop:
                (run / "results.json").unlink()  # a member still training
        # the weighted cell
        for method in ("SPMO+MO", "IDMO+MO"):
            for w in (0.0, 1.0):
                if ("weighted", (method, w)) in drop:
                    continue
                alpha_bar = ALPHA_BAR[(method, f"w={w:g}")][seed]
                run = fake(
                    ll / f"weighted/{method}/w={w:g},seed={seed}",
                    label=method,
                    w=w,
                    seed=seed,
                    scalars={"alpha_mean": [0.5, alpha_bar, alpha_bar, alpha_bar]},
                    test={"meta_objective": 1.0},
                )
                _finish(run, seconds=3.0)
        run = fake(
            ll / f"weighted/SPMO+MO/w=0.5,seed={seed}",
            label="SPMO+MO",
            w=0.5,
            seed=seed,
            scalars={"alpha_mean": [0.6] * 4},
            test={"meta_objective": META_W05[seed]},
            extra_cfg={"meta": {"num_samples": 1}},
        )
        _finish(run, seconds=3.0)
        _evaluation(run, [True, seed != 1], method="SPMO+MO", seed=seed, setting="w=0.5")
        # the grid's choice at w = 0.5: alpha 0.3
        member = ll / f"grid/spmo/seed={seed}/alpha=0.3"
        _evaluation(member, [seed == 1, seed == 2], method="SPMO", seed=seed, setting="w=0.5")
        if "open_loop" in drop:
            continue
        for method, (means, worsts) in NLL.items():
            for horizon, node in ((1, H1), (10, H10)):
                if method in ("Mean", "Worst") and horizon == 1:
                    continue
                test = {"nll_mean": means[seed], "nll_worst": worsts[seed]}
                if method == "SPMO+MO" and horizon == 10:
                    test["meta_objective"] = META_H10[seed]
                scalars = {}
                if method.endswith("+MO"):
                    scalars["alpha_mean"] = [ALPHA_BAR[(method, f"H={horizon}")][seed]] * 4
                run = fake(
                    ll / f"open_loop/{method}/H={horizon},seed={seed}",
                    label=method,
                    meta=method.endswith("+MO"),
                    seed=seed,
                    scalars=scalars,
                    test=test,
                    extra_cfg={"meta_objective": node},
                )
                _finish(run, seconds=3.0)
    return root


def test_paired_ranks_p3_trends_and_closed_loop_by_hand(tmp_path, fake_run_factory, bench):
    study = _build(tmp_path / "study", fake_run_factory, bench)
    summary, lines = bench.paper_scale_report(
        study, tmp_path / "out", last_epochs=2, seeds={"lunar_lander": 3}
    )
    env = summary["envs"]["lunar_lander"]
    cells = {(c["cell"], c["method"], c["setting"]): c for c in env["paired"]}

    # w = 0.5: grid's choice alpha 0.3 (val (a - 0.3)^2 + s), test 10 * 0.3 + s
    w05 = cells[("weighted", "SPMO+MO", "w=0.5")]
    choice = [_grid_test(0.3, s) for s in SEEDS]
    d = [m - g for m, g in zip(META_W05, choice)]  # -0.5, 1, -3
    assert [r["grid_alpha"] for r in w05["seeds"]] == [0.3, 0.3, 0.3]
    assert [r["difference"] for r in w05["seeds"]] == pytest.approx(d)
    mean, half = _ci(d)
    stat = w05["difference"]
    assert (stat["mean"], stat["ci95"], stat["n"]) == (pytest.approx(mean), pytest.approx(half), 3)
    assert stat["low"] == pytest.approx(mean - half) and stat["high"] == pytest.approx(mean + half)
    # rank: 1 + grid tests below: seed 0 {0, 1, 2} < 2.5; seed 1 {1, 2, 3, 4} < 5; seed 2 none < 2
    assert w05["ranks"] == [4, 5, 1] and w05["top"] == 1
    # P3: CI [-5.85, 4.19] reaches 0; twins 2 x 4 per seed against 11 x 4
    assert w05["p3"] == {"not_worse": "reproduced", "cheap": True, "met": "reproduced"}
    cost = w05["cost"]
    assert (cost["meta_model_epochs"], cost["grid_model_epochs"]) == (24, 132)
    assert cost["model_epoch_ratio"] == pytest.approx(2 / 11)
    assert cost["meta_seconds"] == pytest.approx(9.0) and cost["grid_seconds"] == pytest.approx(
        33.0
    )

    # H = 10: grid's choice alpha 0 (val_h10 = alpha), test 20; d = 2, 2.5, 3: worse at 95%
    h10 = cells[("open_loop", "SPMO+MO", "H=10")]
    assert [r["grid_alpha"] for r in h10["seeds"]] == [0.0, 0.0, 0.0]
    mean, half = _ci([2.0, 2.5, 3.0])
    assert h10["difference"]["mean"] == pytest.approx(mean) and mean - half > 0
    assert h10["ranks"] == [3, 4, 4]  # 22 > {20, 21}; 22.5 and 23 > {20, 21, 22}
    assert h10["p3"]["met"] == "refuted"
    # no comparison: no IDMO grid; the SPMO grid tracks neither w = 0 nor H = 1
    assert "no finished grid" in cells[("weighted", "IDMO+MO", "w=0")]["reason"]
    assert cells[("weighted", "SPMO+MO", "w=0")]["reason"] == "the SPMO grid does not score w=0"
    assert "reason" in cells[("open_loop", "SPMO+MO", "H=1")]
    assert env["top"] == {"pairs": 6, "top": 2, "share": pytest.approx(1 / 3), "met": False}

    trends = {t["trend"]: t for t in env["trends"]}
    parts = {p["part"]: p for t in trends.values() for p in t["parts"]}

    def check(label, diffs, expected):
        part = parts[label]
        mean, half = _ci(diffs)
        assert part["n"] == len(diffs) and part["mean"] == pytest.approx(mean), label
        assert part["ci95"] == pytest.approx(half, abs=1e-12), label
        assert part["verdict"] == expected, label

    def nll(method, which):
        return NLL[method][0 if which == "nll_mean" else 1]

    for metric, a, b, expected in (
        ("nll_mean", "Worst", "Mean", "reproduced"),  # 2, 2.5, 1.5
        ("nll_worst", "Mean", "Worst", "reproduced"),  # 5, 6, 7
        ("nll_mean", "IDMO+MO", "Mean", "refuted"),  # -0.5, -0.4, -0.6
        ("nll_mean", "Worst", "IDMO+MO", "reproduced"),
        ("nll_worst", "IDMO+MO", "Worst", "reproduced"),  # 2, 2, 2: a zero-width CI
        ("nll_worst", "Mean", "IDMO+MO", "reproduced"),
        ("nll_mean", "SPMO+MO", "Mean", "reproduced"),
        ("nll_mean", "Worst", "SPMO+MO", "not shown"),  # 1, 1.5, 0.5: CI [-0.24, 2.24]
        ("nll_worst", "SPMO+MO", "Worst", "reproduced"),
        ("nll_worst", "Mean", "SPMO+MO", "reproduced"),
    ):
        diffs = [x - y for x, y in zip(nll(a, metric), nll(b, metric))]
        check(f"test {metric}: {a} H=10 - {b} H=10 > 0", diffs, expected)
    assert trends["bias-variance"]["verdict"] == "refuted"
    for method, expected in (("SPMO+MO", "reproduced"), ("IDMO+MO", "not shown")):
        diffs = [x - y for x, y in zip(ALPHA_BAR[(method, "w=1")], ALPHA_BAR[(method, "w=0")])]
        check(f"alpha-bar: {method} w=1 - {method} w=0 > 0", diffs, expected)
        diffs = [x - y for x, y in zip(ALPHA_BAR[(method, "H=10")], ALPHA_BAR[(method, "H=1")])]
        check(f"alpha-bar: {method} H=10 - {method} H=1 != 0", diffs, "reproduced")
    assert trends["alpha-grows-with-w"]["verdict"] == "not shown"
    assert trends["alpha-changes-with-H"]["verdict"] == "reproduced"
    grid_parts = [p["verdict"] for p in trends["matches-the-grid"]["parts"]]
    assert grid_parts == ["reproduced", "refuted"]  # w = 0.5 (weighted), H = 10 (open_loop)
    assert trends["matches-the-grid"]["verdict"] == "refuted"

    # closed loop: success per seed 1, 0.5, 1 (SPMO+MO) and 0, 0.5, 0.5 (the grid's choice)
    loop = {(r["cell"], r["method"]): r for r in env["closed_loop"]}
    meta = loop[("weighted", "SPMO+MO")]["stats"]["success_rate"]
    mean, half = _ci([1.0, 0.5, 1.0])
    assert meta == {"mean": pytest.approx(mean), "ci95": pytest.approx(half), "n": 3}
    choice = loop[("weighted", "SPMO grid's choice for SPMO+MO")]
    assert choice["setting"] == "w=0.5" and choice["seeds"] == [0, 1, 2]
    assert choice["stats"]["success_rate"]["mean"] == pytest.approx(1 / 3)
    assert choice["stats"]["final_distance_mean"]["mean"] == pytest.approx(0.5 - 0.5 / 3)

    # what is missing, and the files
    assert "raw_w: no runs yet (eq. 17 on the raw NLL (shift=none))" in env["missing"]
    assert "grid: IDMO seed 0: 11 of 11 members not finished" in env["missing"]
    assert "weighted: IDMO+MO w=0.5: seeds 0, 1, 2 not finished" in env["missing"]
    assert "open_loop: Mean H=1: seeds 0, 1, 2 not finished" in env["missing"]
    written = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert written["envs"]["lunar_lander"]["top"]["top"] == 2
    assert sorted(written["figures"]) == ["paired_lunar_lander.png", "ranks.png"]
    assert all((tmp_path / "out" / name).is_file() for name in written["figures"])
    md = (tmp_path / "out" / "report.md").read_text()
    assert md == "\n".join(lines)
    row = next(line for line in lines if line.startswith("| weighted | SPMO+MO | w=0.5 | SPMO |"))
    assert "| 0: 0.3, 1: 0.3, 2: 0.3 | -0.5, 1, -3 |" in row and "| 4, 5, 1 | 1/3 |" in row
    assert "P3 met in 1 of 2 cells with a grid." in lines
    assert "No runs (no " in md  # predator_prey


def test_a_partial_study_lists_what_is_missing_and_computes_the_rest(
    tmp_path, fake_run_factory, bench
):
    drop = {("grid", (2, 1.0)), ("weighted", ("IDMO+MO", 0.0)), "open_loop"}
    study = _build(tmp_path / "study", fake_run_factory, bench, drop=drop)
    summary, _ = bench.paper_scale_report(study, tmp_path / "out", last_epochs=2)
    env = summary["envs"]["lunar_lander"]
    assert env["seeds_expected"] == [0, 1, 2, 3, 4]  # the default for LunarLander
    assert "grid: SPMO seed 2: 1 of 11 members not finished" in env["missing"]
    assert "weighted: IDMO+MO w=0: seeds 0, 1, 2, 3, 4 not finished" in env["missing"]
    assert "weighted: SPMO+MO w=0.5: seeds 3, 4 not finished" in env["missing"]
    assert "open_loop: no runs yet (eq. 18, utopia)" in env["missing"]
    (w05,) = [c for c in env["paired"] if c["setting"] == "w=0.5"]
    assert w05["seeds"][2]["unpaired"] == "its grid has 10 of 11 members finished"
    mean, half = _ci([-0.5, 1.0])  # seeds 0 and 1 only: t(1) = 12.706
    assert w05["difference"]["n"] == 2 and w05["difference"]["ci95"] == pytest.approx(half)
    assert w05["ranks"] == [4, 5]
    trends = {t["trend"]: t for t in env["trends"]}
    # IDMO+MO at w = 0 is missing: its part has no seeds, the SPMO+MO part decides nothing more
    assert [p["n"] for p in trends["alpha-grows-with-w"]["parts"]] == [0, 3]
    assert trends["alpha-grows-with-w"]["verdict"] == "incomplete"
    assert trends["bias-variance"]["verdict"] == "incomplete"  # no open-loop runs at all


# ----------------------------------------------------------------- the command line


def _run_dir(path, cfg, scalars, test, *, epochs=3, seconds=2.0):
    path.mkdir(parents=True)
    (path / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
    scalar_dir = path / "logs" / "train" / "scalars"
    scalar_dir.mkdir(parents=True)
    for name, values in scalars.items():
        (scalar_dir / f"{name}.csv").write_text("".join(f"{i},{v}\n" for i, v in enumerate(values)))
    results = {"test": test, "epochs": epochs, "train_seconds": seconds}
    (path / "results.json").write_text(json.dumps(results))


def _plain(cfg):
    return OmegaConf.to_container(cfg, resolve=True)


def test_cli_on_the_layout_of_study_sh_paper(tmp_path, compose_train, bench):
    """The directories and configs of ``study.sh OUT paper`` (2 seeds), made-up numbers."""
    rng = np.random.default_rng(0)
    root = tmp_path / "OUT" / "paper" / "lunar_lander"
    grid_name = "population.alpha=_0.0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9,1.0_"
    numbers = {}
    for loss in ("spmo", "idmo"):
        base = _plain(compose_train("study=lunar_lander_alpha_grid", f"recipe=lunar_lander/{loss}"))
        for seed in (0, 1):
            for alpha in bench.GRID_ALPHAS:
                cfg = base | {"seed": seed, "loss": base["loss"] | {"alpha": alpha}}
                cfg["split"] = cfg["split"] | {"seed": seed}
                values = dict(zip(("w0", "w1", "h1", "h10", "mean", "worst"), rng.random(6)))
                numbers[(loss, seed, alpha)] = values
                scalars = {f"val_{k}": [9.0, values[k]] for k in ("w0", "w1", "h1", "h10")}
                scalars |= {"val_nll_mean": [9.0, values["mean"]]}
                scalars |= {"val_nll_worst": [9.0, values["worst"]]}
                scalars["val_meta"] = [9.0, 0.5 * (values["w0"] + values["w1"])]
                test = {f"meta_objective_{k}": 2 * values[k] for k in ("w0", "w1", "h1", "h10")}
                test |= {"nll_mean": 2 * values["mean"], "nll_worst": 2 * values["worst"]}
                test["meta_objective"] = 2 * scalars["val_meta"][-1]  # its own: w = 0.5
                job = root / f"grid/lunar_lander/{loss}/{grid_name},seed={seed}"
                _run_dir(job / f"alpha={alpha:g}", cfg, scalars, test, seconds=0.5)
    cells = [
        ("weighted", "lunar_lander_weighted", [("meta_objective.w", w) for w in (0, 0.5, 1)]),
        ("open_loop", "lunar_lander_open_loop", [("meta_objective.horizon", h) for h in (1, 10)]),
        ("raw_w", "lunar_lander_weighted", [("meta_objective.w", 0.5)]),
        ("raw_h10", "lunar_lander_open_loop", [("meta_objective.horizon", 10)]),
    ]
    meta_test = {}
    for cell, preset, settings in cells:
        methods = (
            ("mean", "worst", "idmo_mo", "spmo_mo")
            if cell == "open_loop"
            else ("idmo_mo", "spmo_mo")
        )
        shift = ["meta_objective.shift=none"] if cell.startswith("raw") else []
        for method in methods:
            for key, value in settings:
                over = [f"study={preset}", f"recipe=lunar_lander/{method}", f"{key}={value}"]
                base = _plain(compose_train(*over, *shift))
                for seed in (0, 1):
                    cfg = base | {"seed": seed, "split": base["split"] | {"seed": seed}}
                    objective = float(rng.random()) + 0.5
                    meta_test[(cell, method, value, seed)] = objective
                    name = f"{key}={value},seed={seed}"
                    _run_dir(
                        root / f"{cell}/lunar_lander/{method}/{name}",
                        cfg,
                        {"alpha_mean": [0.5, 0.6], "val_meta": [9.0, 1.0]},
                        {"meta_objective": objective, "nll_mean": 1.0, "nll_worst": 2.0},
                        seconds=4.0,
                    )
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "OUT"), "--last", "1"]
        + ["--seeds", "lunar_lander=2", "--out", str(tmp_path / "rep")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert "### Paired by seed, test split" in out.stdout and "### The paper's trends" in out.stdout
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    env = summary["envs"]["lunar_lander"]
    cells = {(c["cell"], c["method"], c["setting"]): c for c in env["paired"]}
    # SPMO+MO at w = 0.5 against the SPMO grid, w = 0.5 rebuilt from the tracked w = 0 and 1
    for cell, setting, pick in (
        ("weighted", "w=0.5", lambda v: 0.5 * (v["w0"] + v["w1"])),
        ("open_loop", "H=10", lambda v: v["h10"]),
        ("raw_w", "w=0.5 raw", lambda v: 0.5 * (v["mean"] + v["worst"])),  # raw mean, worst NLL
    ):
        entry = cells[(cell, "SPMO+MO", setting)]
        value = 0.5 if cell != "open_loop" else 10
        for seed, row in zip((0, 1), entry["seeds"]):
            val = {a: pick(numbers[("spmo", seed, a)]) for a in bench.GRID_ALPHAS}
            alpha = min(val, key=val.get)
            test = 2 * val[alpha]
            mine = meta_test[(cell, "spmo_mo", value, seed)]
            assert row.get("grid_alpha") == alpha, row
            assert row["difference"] == pytest.approx(mine - test), (cell, seed)
            tests = [2 * v for v in val.values()]
            assert row["rank"] == 1 + sum(t < mine for t in tests)
        assert entry["cost"]["grid_model_epochs"] == 2 * 11 * 3
        assert entry["cost"]["grid_seconds"] == pytest.approx(2 * 11 * 0.5)
    assert cells[("open_loop", "IDMO+MO", "H=1")]["grid"] == "IDMO"
    assert "does not score H=10 raw" in cells[("raw_h10", "SPMO+MO", "H=10 raw")]["reason"]
    assert len([c for c in env["paired"] if "ranks" in c]) == 12  # 2 x (3 w + 2 H + raw w)
    assert env["missing"][-1].startswith("raw_h10: 4 of 4 finished runs have no evaluation.json")
    assert (tmp_path / "rep" / "paired_lunar_lander.png").is_file()
    # not a study: one line, status 2
    (tmp_path / "empty").mkdir()
    bad = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "empty")], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "no paper/<env>/ directory" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and "Traceback" not in bad.stderr


def test_the_scripts_examples(bench):
    import doctest

    result = doctest.testmod(bench)
    assert result.attempted >= 6 and result.failed == 0


def test_a_split_with_fewer_windows_than_asked_still_matches_grid_and_meta(
    tmp_path, compose_train, bench
):
    """check_horizon lowers num_sequences alike for the meta-objective and a tracked one.

    A validation split of two episodes (12 and 15 transitions) holds 9 windows of H = 10
    and 27 of H = 1, fewer than the 256 asked: the meta-optimised run at H = 10 records 9,
    and so must the grid's tracked ``h10``, or the open-loop cell is "not compared".
    """
    from torchrl_bv.data.synthetic import example_transitions
    from torchrl_bv.experiment.build import check_horizon
    from torchrl_bv.report.grid import objective_key

    validation = example_transitions(episode_length=[12, 15])
    grid_cfg = compose_train("study=lunar_lander_alpha_grid", "recipe=lunar_lander/spmo")
    meta_cfg = compose_train(
        "study=lunar_lander_open_loop", "recipe=lunar_lander/spmo_mo", "meta_objective.horizon=10"
    )
    check_horizon(grid_cfg, validation)
    check_horizon(meta_cfg, validation)
    assert meta_cfg.meta_objective.num_sequences == 9
    assert grid_cfg.val_objectives.h10.num_sequences == 9
    assert grid_cfg.val_objectives.h1.num_sequences == 27
    assert objective_key(_plain(meta_cfg.meta_objective)) == ("H", 10.0, "utopia", 9)
    assert objective_key(_plain(grid_cfg.val_objectives.h10)) == ("H", 10.0, "utopia", 9)

    root = tmp_path / "OUT" / "paper" / "lunar_lander"
    grid, meta = _plain(grid_cfg), _plain(meta_cfg)
    for seed in (0, 1):
        for alpha in bench.GRID_ALPHAS:
            cfg = grid | {"seed": seed, "loss": grid["loss"] | {"alpha": alpha}}
            cfg["split"] = cfg["split"] | {"seed": seed}
            _run_dir(
                root / f"grid/spmo/seed={seed}/alpha={alpha:g}",
                cfg,
                {"val_meta": [1.0], "val_h10": [(alpha - 0.4) ** 2 + seed]},
                {"meta_objective": 1.0, "meta_objective_h10": 10 * alpha},
            )
        cfg = meta | {"seed": seed, "split": meta["split"] | {"seed": seed}}
        _run_dir(
            root / f"open_loop/spmo_mo/seed={seed}",
            cfg,
            {"alpha_mean": [0.5], "val_meta": [1.0]},
            {"meta_objective": 3.0 + seed},
        )
    summary, _ = bench.paper_scale_report(
        tmp_path / "OUT", tmp_path / "rep", last_epochs=1, seeds={"lunar_lander": 2}
    )
    cells = {(c["cell"], c["setting"]): c for c in summary["envs"]["lunar_lander"]["paired"]}
    h10 = cells[("open_loop", "H=10")]
    assert h10.get("grid") == "SPMO", h10
    assert [r["grid_alpha"] for r in h10["seeds"]] == [0.4, 0.4]  # val (a - 0.4)^2 + s
    assert [r["difference"] for r in h10["seeds"]] == pytest.approx([3.0 - 4.0, 4.0 - 4.0])


def test_a_run_whose_num_sequences_were_lowered_resumes_with_the_same_command(
    tmp_path, compose_train
):
    """The saved config holds the lowered values; the same command (256) resumes it."""
    from torchrl_bv.data.synthetic import example_transitions
    from torchrl_bv.experiment.build import check_horizon
    from torchrl_bv.experiment.errors import RunDirectoryError
    from torchrl_bv.experiment.rundir import RunDirectory
    from torchrl_bv.experiment.train import _check_same_config, check_lowered

    validation = example_transitions(episode_length=[12, 15])  # 9 windows of H = 10
    overrides = ("study=lunar_lander_alpha_grid", "recipe=lunar_lander/spmo")
    first = compose_train(*overrides)
    check_horizon(first, validation)
    run_dir = RunDirectory(tmp_path / "run")
    run_dir.path.mkdir()
    run_dir.write_config(first)
    again = compose_train(*overrides)  # asks 256 again
    assert again.val_objectives.h10.num_sequences == 256
    assert _check_same_config(run_dir, again) is None
    check_horizon(again, validation)
    check_lowered(run_dir, again)
    # a run that asked for 5 of the 9 windows is not resumed with 256 (it would score 9)
    fewer = compose_train(*overrides, "val_objectives.h10.num_sequences=5")
    check_horizon(fewer, validation)
    run_dir.write_config(fewer)
    again = compose_train(*overrides)
    assert _check_same_config(run_dir, again) is None
    check_horizon(again, validation)
    with pytest.raises(
        RunDirectoryError, match=r"val_objectives.h10.num_sequences was 5 and is now 9"
    ):
        check_lowered(run_dir, again)
    # any other change is refused before the data is loaded, as before
    with pytest.raises(RunDirectoryError, match="val_objectives.h10.horizon was 10 and is now 9"):
        _check_same_config(run_dir, compose_train(*overrides, "val_objectives.h10.horizon=9"))
