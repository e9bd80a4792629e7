"""A diverged run is said so: one line, exit status 3, recorded in results.json and the report."""

import json

from torchrl_bv.experiment.divergence import MARGIN_NATS_PER_DIM

ARGS = ("recipe=lunar_lander/mean", "profile=smoke")


def test_diverged_run_exits_3_and_is_recorded(cli, tmp_path, datasets):
    data = f"dataset.path={datasets['lunar_lander']}"
    status, out, err = cli("train", *ARGS, data, "optimizer.lr=1e2", "hydra.run.dir=bad")
    lines = [line for line in err.splitlines() if line.strip()]
    assert status == 3 and len(lines) == 1 and "Traceback" not in err, err
    assert "bad: training diverged: the validation NLL of epoch 1" in lines[0]
    assert "optimizer.lr" in lines[0]
    # the log says so too, and does not present it as a finished run to report on
    assert "bad: training diverged (the validation NLL of epoch 1" in out + err
    assert "finished" not in out + err and "figures:" not in out + err
    assert "(a diverged run: torchrl-bv report lists it under 'Diverged runs'" in out
    results = json.loads((tmp_path / "bad" / "results.json").read_text())
    verdict = results["divergence"]
    assert verdict["diverged"] is True and verdict["val_nll_mean"] > verdict["bound"]
    assert verdict["bound"] == verdict["reference_nll"] + MARGIN_NATS_PER_DIM * 8
    # every test metric is a finite number or null (never NaN in the JSON)
    assert all(v is None or abs(v) < float("inf") for v in results["test"].values())

    status, out, err = cli("train", *ARGS, data, "hydra.run.dir=good")
    assert status == 0, err
    assert "good: finished, test metrics" in out + err and "figures: torchrl-bv report" in out
    good = json.loads((tmp_path / "good" / "results.json").read_text())["divergence"]
    assert good["diverged"] is False and good["reason"] is None
    assert (
        good["val_nll_mean"] < good["bound"] and good["reference_nll"] == verdict["reference_nll"]
    )

    status, _, err = cli("train", tmp_path / "bad")  # finished, still diverged: still 3
    assert status == 3 and "training diverged" in err

    # a loss that turns NaN stops training at once: the same status, one line, no results
    status, _, err = cli("train", *ARGS, data, "optimizer.lr=1e4", "hydra.run.dir=nan")
    assert status == 3 and len(err.strip().splitlines()) == 1, err
    assert "the training loss became NaN/inf" in err
    assert not (tmp_path / "nan" / "results.json").exists()

    status, _, err = cli("report", tmp_path)
    assert status == 0, err
    md = (tmp_path / "report" / "report.md").read_text()
    assert "3 runs (2 finished, 1 diverged)" in md
    section = md.split("## Diverged runs", 1)[1]
    assert str(tmp_path / "bad") in section and str(tmp_path / "good") not in section
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    tabled = [run for s in summary if "runs" in s for run in s["runs"]]
    assert str(tmp_path / "good") in tabled and str(tmp_path / "bad") not in tabled
    assert [s["run"] for s in summary if "divergence" in s] == [str(tmp_path / "bad")]


def test_diverged_run_of_a_sweep_does_not_stop_it(cli, tmp_path, datasets):
    status, out, err = cli(
        "sweep",
        *ARGS,
        f"dataset.path={datasets['lunar_lander']}",
        "optimizer.lr=1e2,1e4,1e-4",
        "hydra.sweep.dir=sweep",
        "hydra/launcher=basic",
    )
    assert status == 0, err
    verdicts = {
        p.parent.name: json.loads(p.read_text())["divergence"]["diverged"]
        for p in (tmp_path / "sweep").rglob("results.json")
    }
    assert sorted(verdicts.values()) == [False, True], verdicts  # 1e4: NaN, no results
    assert "the training loss became NaN/inf" in out + err  # logged, the sweep went on
