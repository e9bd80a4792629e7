"""Sweeps: Hydra multirun through the local launcher and Ray, resumable, then reported."""

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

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


@contextlib.contextmanager
def _ray_head(root):
    """A Ray head on 127.0.0.1 only (``ray start --head --block``), stopped on exit.

    Token authentication (Ray's default) with a token of this test only; Ray's loopback
    mode (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``) keeps ``ray start`` from replacing
    127.0.0.1 with the machine's address. Stopped by the id of the process started here
    (``ray stop`` would stop every Ray instance of the machine): SIGTERM, whose exit
    handler stops the head's own processes, then SIGKILL to its process group.
    """
    root.mkdir(parents=True, exist_ok=True)
    token = root / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {
        **os.environ,
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_AUTH_TOKEN_PATH": str(token),
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
    }
    env.pop("RAY_ADDRESS", None)
    address = f"127.0.0.1:{port}"
    ray_cli = shutil.which("ray", path=os.path.dirname(sys.executable)) or "ray"
    log = (root / "head.log").open("w")
    head = subprocess.Popen(
        [
            *(ray_cli, "start", "--head", "--block", "--disable-usage-stats"),
            *("--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=2"),
            *("--include-dashboard=false", f"--temp-dir={root / 'ray'}"),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 90
        while True:
            status = subprocess.run(
                [ray_cli, "status", f"--address={address}"],
                capture_output=True,
                env=env,
                timeout=60,
            )
            if status.returncode == 0:
                break
            assert head.poll() is None, (root / "head.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "the Ray head did not start within 90 s"
            time.sleep(0.5)
        yield address, env
    finally:
        head.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            head.wait(timeout=30)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(head.pid, signal.SIGKILL)  # what is left of the head's group
        head.wait(timeout=10)
        log.close()


def test_ray_sweep_joins_a_ray_cluster(tmp_path, datasets):
    """docs/usage.md's way onto a cluster: `hydra/launcher=ray ...ray.init.address=HEAD`."""
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'torchrl_bv[ray]')")
    if not has_module("hydra_plugins.hydra_ray_launcher"):
        pytest.skip("hydra-ray-launcher is not installed (pip install 'torchrl_bv[ray]')")
    sweep_dir = tmp_path / "sweep"
    # a short path: Ray's sockets live under the temporary dir (107-byte socket paths)
    root = Path(tempfile.mkdtemp(prefix="bvray", dir="/tmp"))
    try:
        with _ray_head(root) as (address, env):
            proc = subprocess.run(
                [
                    *(sys.executable, "-m", "torchrl_bv", "sweep"),
                    "hydra/launcher=ray",
                    f"hydra.launcher.ray.init.address={address}",
                    "recipe=predator_prey/mean",
                    "seed=0,1",
                    "profile=smoke",
                    f"dataset.path={datasets['predator_prey']}",
                    f"hydra.sweep.dir={sweep_dir}",
                ],
                capture_output=True,
                text=True,
                timeout=400,
                cwd=tmp_path,
                env={**env, "TORCHRL_BV_CACHE": str(tmp_path / "cache")},
            )
    finally:
        shutil.rmtree(root, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = proc.stdout + proc.stderr
    assert f"Connecting to existing Ray cluster at address: {address}" in log, log[-3000:]
    assert "Ray Launcher is launching 2 jobs" in log
    assert "is validated against ConfigStore schema" not in log
    runs = _runs(sweep_dir)
    assert [r.name.rsplit(",", 1)[-1] for r in runs] == ["seed=0", "seed=1"]
    assert [json.loads((r / "results.json").read_text())["seed"] for r in runs] == [0, 1]


def _launcher_config(cli, *args):
    from omegaconf import OmegaConf

    status, out, err = cli("sweep", *args, "--cfg", "hydra")
    assert status == 0, err
    return OmegaConf.create(out).hydra.launcher


def test_ray_launcher_configs_for_a_cluster_and_for_this_machine(cli):
    if not has_module("hydra_plugins.hydra_ray_launcher"):
        pytest.skip("hydra-ray-launcher is not installed (pip install 'torchrl_bv[ray]')")
    ray = _launcher_config(
        cli, "hydra/launcher=ray", "hydra.launcher.ray.init.address=10.0.0.1:6379"
    )
    assert ray._target_ == "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
    # present and null: the launcher's setdefault(object_store_memory, 75 MB) keeps it,
    # and ray.init refuses any other value when it joins a cluster
    assert "object_store_memory" in ray.ray.init and ray.ray.init.object_store_memory is None
    assert ray.ray.init.address == "10.0.0.1:6379"
    local = _launcher_config(cli, "hydra/launcher=ray_local")
    assert local.ray.init.object_store_memory == 78643200  # as before: the launcher's default
    assert local.ray.init._node_ip_address == "127.0.0.1" and local.ray.init.address is None
    assert local.ray.remote.num_cpus == 1


class _FakeSlurmExecutor:
    """Stands in for ``submitit.AutoExecutor``: records what would be submitted."""

    made: list = []

    def __init__(self, cluster, **init):
        self.cluster, self.init, self.params, self.jobs = cluster, init, {}, []
        _FakeSlurmExecutor.made.append(self)

    def update_parameters(self, **params):
        self.params.update(params)

    def map_array(self, fn, *columns):
        from hydra.core.utils import JobReturn, JobStatus

        self.jobs = [list(overrides) for overrides in columns[0]]
        done = JobReturn(overrides=[], status=JobStatus.COMPLETED, _return_value=None)
        return [types.SimpleNamespace(results=lambda: [done]) for _ in self.jobs]


def test_slurm_sweep_submits_one_job_per_run(cli, tmp_path, monkeypatch):
    """What a 2-run SLURM sweep hands to submitit, without a cluster."""
    if not has_module("hydra_plugins.hydra_submitit_launcher"):
        pytest.skip("hydra-submitit-launcher is not installed (pip install 'torchrl_bv[slurm]')")
    import submitit

    monkeypatch.setattr(submitit, "AutoExecutor", _FakeSlurmExecutor)
    monkeypatch.setattr(_FakeSlurmExecutor, "made", [])
    real_which = shutil.which
    monkeypatch.setattr(shutil, "which", lambda n, *a, **k: n if n == "sbatch" else real_which(n))
    status, _, err = cli(
        "sweep",
        "hydra/launcher=slurm",
        "hydra.launcher.partition=cpu",
        'hydra.launcher.setup=["source ~/venv/bin/activate"]',
        "recipe=lunar_lander/mean",
        "seed=0,1",
        "profile=smoke",
        "hydra.sweep.dir=sweep",
    )
    assert status == 0, err
    (executor,) = _FakeSlurmExecutor.made
    assert executor.cluster == "slurm"
    assert executor.init["folder"] == "sweep/.submitit/%j"
    expected = {
        "timeout_min": 120,
        "cpus_per_task": 1,
        "gpus_per_node": 0,
        "mem_gb": 4,
        "nodes": 1,
        "tasks_per_node": 1,
        "slurm_partition": "cpu",
        "slurm_array_parallelism": 256,
        "slurm_setup": ["source ~/venv/bin/activate"],
    }
    assert {k: executor.params.get(k) for k in expected} == expected
    assert [
        sorted(o for o in job if o.startswith(("seed=", "resume="))) for job in executor.jobs
    ] == [
        ["resume=True", "seed=0"],  # the sweeper writes the parsed value back
        ["resume=True", "seed=1"],
    ]
