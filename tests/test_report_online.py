"""The report's online section (report/online.py): mbrl.json curves and table over seeds."""

import json
import math

from omegaconf import OmegaConf

from torchrl_bv.report import make_report
from torchrl_bv.report.stats import t_quantile_975


def _mbrl_run(run_dir, *, seed, captures, env="predator_prey", label="SPMO+MO", meta=True):
    run_dir.mkdir(parents=True)
    cfg = {
        "env": env,
        "seed": seed,
        "method": {"label": label, "meta": meta},
        "mbrl": {"iterations": len(captures)},
        "meta_objective": {"w": 0.5},
    }
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
    records = [
        {
            "iteration": i,
            "env_steps": 25 * (i + 1) + seed,
            "capture_rate": c,
            "captures_mean": 2.0 * c,
            "return_mean": 20.0 * c,
            "timeout_rate": 1.0,
            "capture_step_mean": None,
            "model_nll_mean": 1.0 + i,
            "alpha_mean": 0.5,
        }
        for i, c in enumerate(captures)
    ]
    (run_dir / "mbrl.json").write_text(json.dumps(records))


def test_online_section_averages_every_iteration_over_seeds(tmp_path):
    _mbrl_run(tmp_path / "a" / "s0", seed=0, captures=[0.0, 0.5])
    _mbrl_run(tmp_path / "a" / "s1", seed=1, captures=[1.0, 1.0, 1.0])  # one more iteration
    _mbrl_run(tmp_path / "b", seed=0, captures=[0.25], label="Mean", meta=False)
    out = make_report(tmp_path)
    assert (out / "online_predator_prey.png").is_file()
    text = (out / "report.md").read_text()
    assert "## Online model-based RL" in text and "3 online runs" in text
    groups = {g["method"]: g for g in json.loads((out / "online.json").read_text())}
    spmo = groups["SPMO+MO"]["iterations"]
    assert len(spmo) == 3 and spmo[2]["capture_rate"]["n"] == 1
    # iteration 1: seeds 0.5 and 1.0 -> mean 0.75, half-width t(1) * s / sqrt(2)
    assert spmo[1]["capture_rate"]["mean"] == 0.75
    half = t_quantile_975(1) * math.sqrt(((0.5 - 0.75) ** 2 + (1.0 - 0.75) ** 2) / 1) / math.sqrt(2)
    assert math.isclose(spmo[1]["capture_rate"]["ci95"], half)
    assert spmo[1]["env_steps"]["mean"] == 50.5
    assert spmo[0]["capture_step_mean"]["n"] == 0  # None: no capture, left out
    # the table shows the last iteration every seed finished (1), clipped to [0, 1]
    row = next(line for line in text.splitlines() if line.startswith("| SPMO+MO"))
    assert "| 2 | 1 | 50.5 ± " in row and "0.75 [0, 1]" in row
    assert json.loads((out / "summary.json").read_text()) == []


def test_mbrl_runs_stay_out_of_the_offline_tables(tmp_path, fake_run_factory):
    fake_run_factory(tmp_path / "offline", scalars={"alpha_mean": [0.5, 0.6]})
    _mbrl_run(tmp_path / "online", seed=0, captures=[0.0])
    out = make_report(tmp_path)
    summary = json.loads((out / "summary.json").read_text())
    assert [c["runs"] for c in summary] == [[str(tmp_path / "offline")]]
    text = (out / "report.md").read_text()
    assert "## Test split" in text and "## Online model-based RL" in text
