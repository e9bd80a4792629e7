"""Sweeps: Hydra multirun through the local launcher and Ray, resumable, then reported."""

import json
import os
import subprocess
import sys

import pytest
from matplotlib import image as mpimg

from torchrl_bv.cli import has_module
from torchrl_bv.report import read_scalar_csv
from torchrl_bv.report.summary import format_stat


def _runs(sweep_dir):
    return sorted(p.parent for p in sweep_dir.rglob("results.json") if "report" not in p.parts)


def test_local_sweep_is_resumable_and_reported(cli, tmp_path, datasets):
    sweep_dir = tmp_path / "sweep"
    args = (
        "sweep",
        "recipe=lunar_lander/mean,lunar_lander/spmo_mo",
        "profile=smoke",
        f"dataset.path={datasets['lunar_lander']}",
        f"hydra.sweep.dir={sweep_dir}",
        "hydra.launcher.n_jobs=2"
        if has_module("hydra_plugins.hydra_joblib_launcher")
        else "seed=0",
    )
    status, out, err = cli(*args)
    assert status == 0, err
    runs = _runs(sweep_dir)
    assert [r.parent.relative_to(sweep_dir).as_posix() for r in runs] == [
        "lunar_lander/mean",
        "lunar_lander/spmo_mo",
    ]
    assert all(r.name.endswith("profile=smoke") for r in runs)
    stamps = {r: (r / "results.json").stat().st_mtime_ns for r in runs}

    status, out, err = cli(*args)  # the same sweep again: every run is skipped
    assert status == 0, err
    assert {r: (r / "results.json").stat().st_mtime_ns for r in runs} == stamps

    status, _, err = cli("report", sweep_dir)
    assert status == 0, err
    md = (sweep_dir / "report" / "report.md").read_text()
    pngs = sorted((sweep_dir / "report").glob("*.png"))
    assert {p.name.split("_lunar")[0] for p in pngs} == {
        "alpha_curves",  # no alpha_vs_w: a single w
        "boxplots",
        "test_metrics",
    }
    for png in pngs:
        rgb = mpimg.imread(png)[..., :3]
        assert rgb.std() > 0.05
    # The table's test numbers are the runs' results.json (one seed: no CI).
    for run in runs:
        res = json.loads((run / "results.json").read_text())
        label = res["method"]
        row = next(
            line for line in md.splitlines() if line.startswith(f"| lunar_lander | {label} |")
        )
        assert format_stat(res["test"]["nll_worst"], float("nan"), 1) in row
        # and the validation table's val_meta is the mean of the final epochs of the CSV
        val = read_scalar_csv(next(run.rglob("val_meta.csv")))
        vrow = [line for line in md.splitlines() if line.startswith(f"| lunar_lander | {label} |")][
            1
        ]
        assert format_stat(sum(val.values()) / len(val), float("nan"), 1) in vrow


def _ray_can_start():
    code = (
        "import ray; ray.init(num_cpus=1, include_dashboard=False, _node_ip_address='127.0.0.1');"
        "print(ray.get(ray.remote(lambda: 41 + 1).remote())); ray.shutdown()"
    )
    try:
        proc = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
        )
    except subprocess.TimeoutExpired:
        return False, "ray.init timed out after 120 s"
    return proc.returncode == 0 and "42" in proc.stdout, proc.stderr.strip().splitlines()[-1:]


def test_ray_sweep_on_loopback(tmp_path, datasets):
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'torchrl_bv[ray]')")
    if not has_module("hydra_plugins.hydra_ray_launcher"):
        pytest.skip("hydra-ray-launcher is not installed (pip install 'torchrl_bv[ray]')")
    sweep_dir = tmp_path / "ray_sweep"
    cmd = [
        sys.executable,
        "-m",
        "torchrl_bv",
        "sweep",
        "hydra/launcher=ray_local",
        "hydra.launcher.ray.init.num_cpus=2",
        "recipe=predator_prey/mean",
        "seed=0,1",
        "profile=smoke",
        f"dataset.path={datasets['predator_prey']}",
        f"hydra.sweep.dir={sweep_dir}",
    ]
    env = {
        **os.environ,
        "RAY_USAGE_STATS_ENABLED": "0",
        "TORCHRL_BV_CACHE": str(tmp_path / "cache"),
    }
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    if proc.returncode != 0:
        ok, why = _ray_can_start()
        if not ok:
            pytest.skip(f"Ray cannot start a local instance on this machine: {why}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Ray Launcher is launching 2 jobs" in proc.stdout + proc.stderr
    runs = _runs(sweep_dir)
    assert [r.name.rsplit(",", 1)[-1] for r in runs] == ["seed=0", "seed=1"]
    results = [json.loads((r / "results.json").read_text()) for r in runs]
    assert [r["seed"] for r in results] == [0, 1]
    assert results[0]["test"] != results[1]["test"]  # different seeds, different models
    report = subprocess.run(
        [sys.executable, "-m", "torchrl_bv", "report", str(sweep_dir)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert report.returncode == 0, report.stderr
    md = (sweep_dir / "report" / "report.md").read_text()
    assert "| predator_prey | Mean | w=0.5 | 2 |" in md
