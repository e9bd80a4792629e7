import json
import math
import statistics

import numpy as np
import pytest
from matplotlib import image as mpimg

from torchrl_bv.cli import main
from torchrl_bv.report import find_runs, make_report, mean_ci95, read_scalar_csv
from torchrl_bv.report.summary import format_stat

EPOCHS = 8
SEEDS = (0, 1, 2)


def _alpha(w, seed, e):
    return 0.2 + 0.5 * w + 0.01 * seed - 0.002 * e


def _scalars(w, seed, offset):
    return {
        "alpha_mean": [_alpha(w, seed, e) for e in range(EPOCHS)],
        "val_meta": [offset + 1.0 / (e + 1) + 0.1 * seed for e in range(EPOCHS)],
        "val_nll_mean": [offset - 0.1 * e + 0.05 * seed for e in range(EPOCHS)],
        "val_nll_worst": [offset + 3.0 - 0.2 * e + seed for e in range(EPOCHS)],
    }


def _test(w, seed):
    return {
        "nll_mean": -1.0 + 0.1 * seed + w,
        "nll_worst": 4.0 + 0.5 * seed,
        "open_loop_nll_h1": -0.5 + 0.2 * seed,
        "open_loop_nll_h10": 2.0 + 0.3 * seed,
    }


@pytest.fixture
def sweep_dir(tmp_path, fake_run_factory):
    root = tmp_path / "sweep"
    for label, offset in (("IDMO+MO", 0.0), ("SPMO+MO", 0.5)):
        for w in (0.0, 1.0):
            for seed in SEEDS:
                fake_run_factory(
                    root / label / f"w={w},seed={seed}",
                    label=label,
                    w=w,
                    seed=seed,
                    scalars=_scalars(w, seed, offset),
                    test=_test(w, seed),
                )
    for seed in SEEDS:  # a baseline without alpha, and one unfinished run
        fake_run_factory(
            root / "Mean" / f"seed={seed}",
            label="Mean",
            meta=False,
            w=0.5,
            seed=seed,
            scalars={k: v for k, v in _scalars(0.5, seed, 1.0).items() if k != "alpha_mean"},
            test=None if seed == 2 else _test(0.5, seed),
        )
    return root


def _row(md, prefix, skip=4):
    line = next(line for line in md.splitlines() if line.startswith(prefix))
    return [c.strip() for c in line.strip("|").split("|")][skip:]


def test_read_scalar_csv_last_line_wins(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("0,1.0\n1,2.0\n2,3.0\n1,2.5\n2,3.5\n")  # resumed after epoch 0
    assert read_scalar_csv(p) == {0: 1.0, 1: 2.5, 2: 3.5}


def test_mean_ci95_matches_statistics():
    xs = [0.3, 0.5, 0.9, 1.4]
    m, h, n = mean_ci95(xs)
    assert n == 4
    assert m == pytest.approx(statistics.fmean(xs))
    assert h == pytest.approx(3.182 * statistics.stdev(xs) / 2.0)
    assert math.isnan(mean_ci95([1.0])[1])
    assert mean_ci95([float("nan"), 2.0, 4.0])[:1] == (3.0,)


def test_report_numbers_match_csvs(sweep_dir):
    out = make_report(sweep_dir, last_epochs=5)
    summary = json.loads((out / "summary.json").read_text())
    by_key = {(s["method"], s["setting"]): s for s in summary}
    assert set(by_key) == {
        ("Mean", "w=0.5"),
        ("IDMO+MO", "w=0"),
        ("IDMO+MO", "w=1"),
        ("SPMO+MO", "w=0"),
        ("SPMO+MO", "w=1"),
    }
    # alpha-bar of SPMO+MO at w=1: per seed, the mean of the final 5 CSV rows.
    runs = [
        read_scalar_csv(
            sweep_dir / "SPMO+MO" / f"w=1.0,seed={s}" / "logs/train/scalars/alpha_mean.csv"
        )
        for s in SEEDS
    ]
    per_seed = [statistics.fmean([r[e] for e in range(EPOCHS - 5, EPOCHS)]) for r in runs]
    assert per_seed[0] == pytest.approx(statistics.fmean(_alpha(1.0, 0, e) for e in range(3, 8)))
    stat = by_key[("SPMO+MO", "w=1")]["stats"]["alpha_mean"]
    assert stat["n"] == 3
    assert stat["mean"] == pytest.approx(statistics.fmean(per_seed))
    assert stat["ci95"] == pytest.approx(4.303 * statistics.stdev(per_seed) / math.sqrt(3))
    # Test metrics: the unfinished Mean run is left out (n = 2).
    mean_test = by_key[("Mean", "w=0.5")]["stats"]["test/nll_worst"]
    assert mean_test["n"] == 2
    assert mean_test["mean"] == pytest.approx(statistics.fmean([4.0, 4.5]))
    assert by_key[("Mean", "w=0.5")]["stats"]["alpha_mean"]["n"] == 0
    # The Markdown table shows the same numbers.
    md = (out / "report.md").read_text()
    test_md, val_md = md.split("## Validation")
    assert val_md.startswith(", mean of the final 5 epochs of each run")
    row = _row(val_md, "| lunar_lander | SPMO+MO | w=1 | 3 |")
    assert row[0] == "5"  # epochs averaged per run
    assert format_stat(stat["mean"], stat["ci95"], 3) == row[1]
    t = by_key[("SPMO+MO", "w=1")]["stats"]["test/open_loop_nll_h10"]
    assert t["mean"] == pytest.approx(statistics.fmean(2.0 + 0.3 * s for s in SEEDS))
    assert (
        format_stat(t["mean"], t["ci95"], 3) == _row(test_md, "| lunar_lander | SPMO+MO | w=1 |")[3]
    )
    worst = by_key[("IDMO+MO", "w=0")]["stats"]["val_nll_worst"]
    assert (
        format_stat(worst["mean"], worst["ci95"], 3)
        == _row(val_md, "| lunar_lander | IDMO+MO | w=0 |", skip=5)[3]
    )
    expected = statistics.fmean(
        statistics.fmean(3.0 - 0.2 * e + s for e in range(3, 8)) for s in SEEDS
    )
    assert worst["mean"] == pytest.approx(expected)


def test_report_figures_are_valid_pngs(sweep_dir):
    out = make_report(sweep_dir)
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == [
        "alpha_curves_lunar_lander.png",
        "alpha_vs_w_lunar_lander.png",
        "boxplots_lunar_lander_w_0.png",
        "boxplots_lunar_lander_w_0_5.png",
        "boxplots_lunar_lander_w_1.png",
        "test_metrics_lunar_lander.png",
    ]
    md = (out / "report.md").read_text()
    for name in names:
        img = mpimg.imread(out / name)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
        rgb = img[..., :3]
        assert rgb.std() > 0.05  # not blank
        assert (rgb < 0.5).mean() > 0.005  # some dark ink: text, axes, lines
        assert f"({name})" in md


def test_report_cli(sweep_dir, tmp_path, capsys):
    assert main(["report", str(sweep_dir), "--out", str(tmp_path / "rep")]) == 0
    assert (tmp_path / "rep" / "report.md").is_file()
    assert "report written to" in capsys.readouterr().out


def test_report_single_run(sweep_dir):
    run = sweep_dir / "SPMO+MO" / "w=0.0,seed=1"
    out = make_report(run)
    assert out == run / "report"
    assert len(find_runs(run)) == 1
    assert (out / "alpha_curves_lunar_lander.png").is_file()


def test_report_errors(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("no such directory.") and "\n" not in err
    assert main(["report", str(tmp_path)]) == 2
    assert "no torchrl-bv run found" in capsys.readouterr().err
    bad = tmp_path / "bad"
    (bad / "logs/train/scalars").mkdir(parents=True)
    (bad / "config.yaml").write_text(
        "env: lunar_lander\nseed: 0\nmethod: {label: Mean, meta: false}\n"
    )
    (bad / "logs/train/scalars/val_meta.csv").write_text("0,1.0\noops\n")
    assert main(["report", str(bad)]) == 2
    assert "val_meta.csv:2: expected 'step,value'" in capsys.readouterr().err
    assert np.isfinite(1.0)


# ------------------------------------------------- conditions: only seeds are pooled

_BASE = {
    "model": {"hidden_sizes": [100, 100, 100]},
    "optimizer": {"_target_": "torchrl_bv.optim.TAdam", "lr": 1e-4},
    "train": {"epochs": 4, "progress": False},
    "meta": {"per_agent": False, "optimizer": {"lr": 1e-4}},
}


def _cfg(epochs=4, seed=0, **over):
    cfg = json.loads(json.dumps(_BASE))
    cfg["train"]["epochs"] = epochs
    cfg["split"] = {"seed": seed, "by": "episode"}  # split.seed follows seed, as in train.yaml
    for dotted, value in over.items():
        node = cfg
        *path, last = dotted.split(".")
        for key in path:
            node = node.setdefault(key, {})
        node[last] = value
    return cfg


def _mixed_runs(root, fake_run_factory):
    """The mix of issue #22.3: runs that differ in more than the seed, in one directory."""

    def run(name, label, seed, epochs=4, alpha=None, **over):
        values = [1.0 + 0.1 * e + seed for e in range(epochs)]
        scalars = {"val_meta": values, "val_nll_mean": values}
        if alpha is not None:
            scalars["alpha_mean"] = [alpha] * epochs
        fake_run_factory(
            root / name,
            label=label,
            meta=label.endswith("+MO"),
            seed=seed,
            scalars=scalars,
            test={"nll_mean": float(seed), "nll_worst": 2.0 + seed},
            extra_cfg=_cfg(epochs, seed, **over),
        )

    for seed in (0, 1, 2):  # one condition, though they differ in what changes nothing
        run(
            f"spmo_mo/s{seed}",
            "SPMO+MO",
            seed,
            alpha=0.6,
            **{
                "train.progress": seed == 1,
                "threads": seed + 1,
                "resume": seed == 2,
                "train.checkpoint_every": seed + 1,
                "dataset.cache_dir": f"/cache/{seed}",
                "val_objectives": {"w0": {"w": 0.0}} if seed else {},
            },
        )
    run("quick/s0", "SPMO+MO", 0, epochs=20, alpha=0.5)  # a 20-epoch run beside 4-epoch ones
    run("per_agent/s0", "SPMO+MO", 1, alpha=0.7, **{"meta.per_agent": True})
    run("idmo_mo/s0", "IDMO+MO", 0, alpha=0.1)
    run("idmo_mo/s1", "IDMO+MO", 1, alpha=0.4)
    run(
        "idmo_big/s0",
        "IDMO+MO",
        0,
        alpha=0.3,
        **{"model.hidden_sizes": [200, 200], "optimizer._target_": "torch.optim.Adam"},
    )
    run("mean_e3/s0", "Mean", 0, epochs=3)  # the same seed at 3 and at 5 epochs
    run("mean_e5/s0", "Mean", 0, epochs=5)
    return root


def test_report_pools_only_seeds_and_names_what_differs(tmp_path, fake_run_factory):
    root = _mixed_runs(tmp_path / "mix", fake_run_factory)
    out = make_report(root, last_epochs=5)
    summary = json.loads((out / "summary.json").read_text())
    rows = {s["method"]: (len(s["runs"]), s["stats"]["val_meta"]["n"]) for s in summary}
    assert rows == {
        "Mean (train.epochs=3)": (1, 1),
        "Mean (train.epochs=5)": (1, 1),
        "IDMO+MO": (2, 2),
        "IDMO+MO (model.hidden_sizes=[200,200], optimizer=Adam)": (1, 1),
        "SPMO+MO": (3, 3),
        "SPMO+MO (meta.per_agent=true)": (1, 1),
        "SPMO+MO (train.epochs=20)": (1, 1),
    }
    md = (out / "report.md").read_text()
    # the unlabelled conditions' setup, the most common one
    for shown in ("`train.epochs=4`", "`model.hidden_sizes=[100,100,100]`", "`optimizer=TAdam`"):
        assert shown in md
    assert "`meta.per_agent=false (meta-optimised runs)`" in md
    test_md, val_md = md.split("## Validation")
    assert (
        "| lunar_lander | IDMO+MO (model.hidden_sizes=[200,200], optimizer=Adam) | w=0.5 | 1 |"
        in (test_md)
    )
    # the epochs really averaged: 3 for the 3-epoch run, 5 of 20 for the long one
    assert val_md.startswith(", mean of the final 3-5 epochs of each run")
    assert _row(val_md, "| lunar_lander | Mean (train.epochs=3) |")[0] == "3"
    assert _row(val_md, "| lunar_lander | SPMO+MO (train.epochs=20) |")[0] == "5"
    assert _row(val_md, "| lunar_lander | SPMO+MO | w=0.5 | 3 |")[0] == "4"
    e3 = next(s for s in summary if s["method"] == "Mean (train.epochs=3)")["stats"]
    assert e3["val_meta"]["mean"] == pytest.approx(statistics.fmean([1.0, 1.1, 1.2]))
    # the figures use the conditions' labels
    assert (out / "test_metrics_lunar_lander.png").is_file()


def test_report_refuses_a_seed_twice_in_a_condition(tmp_path, fake_run_factory, capsys):
    root = tmp_path / "dup"
    for name, progress in (("a", True), ("b", False)):  # equal but for the progress bar
        fake_run_factory(
            root / name,
            seed=3,
            scalars={"val_meta": [1.0]},
            extra_cfg=_cfg(**{"train.progress": progress}),
        )
    fake_run_factory(root / "c", seed=3, extra_cfg=_cfg(epochs=5))  # another condition
    status = main(["report", str(root)])
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert status == 2
    assert len(err) == 1 and "Traceback" not in err[0]
    assert f"{root / 'a'} and {root / 'b'}: two runs of the condition" in err[0]
    assert "with seed 3" in err[0]


def test_bounded_intervals_are_clipped_to_their_range(tmp_path, fake_run_factory):
    root = tmp_path / "clip"
    for seed, alpha in ((0, 0.1), (1, 0.4)):  # n = 2: t-quantile 12.706
        fake_run_factory(
            root / f"s{seed}",
            label="IDMO+MO",
            seed=seed,
            scalars={"alpha_mean": [alpha], "val_meta": [1.0 + seed]},
        )
    out = make_report(root)
    stat = json.loads((out / "summary.json").read_text())[0]["stats"]["alpha_mean"]
    half = 12.706 * statistics.stdev([0.1, 0.4]) / math.sqrt(2)  # 1.906: -1.66 to 2.16
    assert stat["mean"] == pytest.approx(0.25) and stat["ci95"] == pytest.approx(half)
    assert (stat["ci95_low"], stat["ci95_high"]) == (0.0, 1.0)
    meta = json.loads((out / "summary.json").read_text())[0]["stats"]["val_meta"]
    assert meta["ci95_low"] == pytest.approx(1.5 - 12.706 * statistics.stdev([1, 2]) / math.sqrt(2))
    val_md = (out / "report.md").read_text().split("## Validation")[1]
    cells = _row(val_md, "| lunar_lander | IDMO+MO |", skip=5)
    assert cells[0] == "0.25 [0, 1]"  # alpha-bar: clipped, said so
    assert cells[1] == format_stat(1.5, 12.706 * statistics.stdev([1, 2]) / math.sqrt(2), 2)


def test_metric_axis_is_robust_to_outliers():
    from torchrl_bv.report.figures import _robust_axis

    # the means span -35..22: linear, a half span (28.5) beyond for the ±700 intervals
    means = [-35.0, -23.0, 22.0]
    scale, (lo, hi) = _robust_axis(means, [m - 700 for m in means], [m + 700 for m in means])
    pad = 0.06 * (57.0 + 57.0)
    assert scale == {"value": "linear"}
    assert (lo, hi) == pytest.approx((-35.0 - 28.5 - pad, 22.0 + 28.5 + pad))
    # one mean 1e4 times the median: symmetric log, linear within ±10 (median |mean| 12)
    means = [8.0, 12.0, 14.0, 1.2e5]
    scale, (lo, hi) = _robust_axis(means, means, means)
    assert scale == {"value": "symlog", "linthresh": 10.0}
    assert lo < 8.0 and hi > 1.2e5
