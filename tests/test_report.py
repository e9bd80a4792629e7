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


def _row(md, prefix):
    line = next(line for line in md.splitlines() if line.startswith(prefix))
    return [c.strip() for c in line.strip("|").split("|")][4:]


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
    row = _row(val_md, "| lunar_lander | SPMO+MO | w=1 | 3 |")
    assert format_stat(stat["mean"], stat["ci95"], 3) == row[0]
    t = by_key[("SPMO+MO", "w=1")]["stats"]["test/open_loop_nll_h10"]
    assert t["mean"] == pytest.approx(statistics.fmean(2.0 + 0.3 * s for s in SEEDS))
    assert (
        format_stat(t["mean"], t["ci95"], 3) == _row(test_md, "| lunar_lander | SPMO+MO | w=1 |")[3]
    )
    worst = by_key[("IDMO+MO", "w=0")]["stats"]["val_nll_worst"]
    assert (
        format_stat(worst["mean"], worst["ci95"], 3)
        == _row(val_md, "| lunar_lander | IDMO+MO | w=0 |")[3]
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
