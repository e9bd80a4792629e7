"""What the reference study and its baselines rely on: tracked validation objectives, the
SPMO branch share, `torchrl-bv tune` (Optuna) and the report's grid view."""

import json
import math

import optuna
import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_bv.experiment.tune import TuneSettings, tune
from torchrl_bv.meta import FixedAlphaTrainer, OpenLoopNLL, TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel
from torchrl_bv.objectives import CVaRSPMOLoss, IDMOLoss, MeanNLLLoss, SPMOLoss
from torchrl_bv.report import find_runs, make_report
from torchrl_bv.report.grid import grid_panels, score
from torchrl_bv.report.runs import DEFAULT_META_LR
from torchrl_bv.report.summary import group_runs, summarise


def _transitions(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 2, generator=g), torch.randn(n, 1, generator=g)
    nxt = TensorDict(observation=0.9 * obs + 0.1 * act, batch_size=[n])
    return TensorDict(observation=obs, action=act, next=nxt, batch_size=[n])


# ------------------------------------------------------------- tracked validation objectives


@pytest.mark.parametrize("trainer_class", [FixedAlphaTrainer, TwinMetaOptimizer])
def test_tracked_objectives_are_the_objectives_of_the_kept_model(trainer_class):
    train, val = _transitions(128), _transitions(48, seed=1)
    torch.manual_seed(0)
    model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
    tracked = {"w0": WeightedMeanWorst(0.0), "w1": WeightedMeanWorst(1.0)}
    trainer = trainer_class(
        IDMOLoss(model), WeightedMeanWorst(0.3), lr=1e-3, val_objectives=tracked
    )
    stats = trainer.train_epoch(train, val)
    with torch.no_grad():
        for name, objective in tracked.items():
            torch.testing.assert_close(stats[f"val_{name}"], float(objective(model, val)))
        # eq. 17 is linear in w for a given model: the report rebuilds any w from w = 0, 1
        torch.testing.assert_close(
            stats["val_meta"], 0.7 * stats["val_w0"] + 0.3 * stats["val_w1"], rtol=1e-5, atol=1e-4
        )


def test_tracked_objective_names_are_checked():
    model = GaussianWorldModel(2, 1, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="would overwrite the statistic val_meta"):
        FixedAlphaTrainer(MeanNLLLoss(model), val_objectives={"meta": WeightedMeanWorst(0.5)})
    with pytest.raises(ValueError, match=r"val_objectives\['h'\] must be a callable"):
        FixedAlphaTrainer(MeanNLLLoss(model), val_objectives={"h": 3})
    with pytest.raises(ValueError, match="names must be letters"):
        FixedAlphaTrainer(MeanNLLLoss(model), val_objectives={"a/b": WeightedMeanWorst(0.5)})


# ------------------------------------------------------------------- SPMO branch share


def test_mean_branch_by_hand():
    model = GaussianWorldModel(2, 1)
    # one column, shifted by its minimum 1: l = (0, 1, 5), L_mean = 2, L_worst = 5
    nll = torch.tensor([[1.0], [2.0], [6.0]])
    assert float(SPMOLoss(model, alpha=0.4).mean_branch(nll)) == 1.0  # 2 >= 0.4 * 5
    assert float(SPMOLoss(model, alpha=0.41).mean_branch(nll)) == 0.0  # 2 < 2.05
    mask = torch.tensor([[True], [True], [False]])  # l = (0, 1): L_mean 0.5, L_worst 1
    assert float(SPMOLoss(model, alpha=0.5).mean_branch(nll, mask)) == 1.0
    assert float(SPMOLoss(model, alpha=0.6).mean_branch(nll, mask)) == 0.0
    assert MeanNLLLoss(model).mean_branch(nll) is None
    assert IDMOLoss(model).mean_branch(nll) is None
    # CVaR at q = 1/3 of (0, 1, 5) is 5: the same switch as SPMO here
    assert float(CVaRSPMOLoss(model, alpha=0.4, q=1 / 3).mean_branch(nll)) == 1.0


@pytest.mark.parametrize("alpha,share", [(0.0, 1.0), (1.0, 0.0)])
def test_fixed_trainer_logs_the_branch_share(alpha, share):
    train = _transitions(256)
    model = GaussianWorldModel(2, 1, hidden_sizes=(8,)).fit_normalizer(train)
    stats = FixedAlphaTrainer(SPMOLoss(model, alpha=alpha), batch_size=32).train_epoch(train)
    # alpha = 0: max(L_mean, 0) is always the mean; alpha = 1: L_worst > L_mean in every batch
    assert stats["train_mean_branch"] == share
    stats = FixedAlphaTrainer(IDMOLoss(model), batch_size=32).train_epoch(train)
    assert "train_mean_branch" not in stats


# ------------------------------------------------------------------------ torchrl-bv tune


def _quadratic_runner(calls):
    def run_trial(overrides, run_dir, callback):
        alpha = float(overrides[-1].split("=", 1)[1])
        calls.append(alpha)
        curve = {}
        for epoch in range(6):
            curve[epoch] = (alpha - 0.7) ** 2 + 1.0 / (epoch + 1)
            callback(epoch, {"val_meta": curve[epoch]})
        return curve

    return run_trial


def test_tune_counts_prunes_and_resumes(tmp_path):
    calls = []
    settings = TuneSettings(trials=6, startup_trials=2, warmup_epochs=1, last_epochs=2)
    out = tune(tmp_path, ["seed=0"], _quadratic_runner(calls), settings)
    states = [t["state"] for t in out["trials"]]
    assert len(states) == 6 and set(states) <= {"complete", "pruned"}
    complete = [t for t in out["trials"] if t["state"] == "complete"]
    best = min(complete, key=lambda t: t["value"])
    assert out["best"]["number"] == best["number"]
    a = best["loss.alpha"]  # value = mean of the last 2 epochs of the curve
    assert best["value"] == pytest.approx((a - 0.7) ** 2 + (1 / 5 + 1 / 6) / 2)
    assert out["model_epochs"] == sum(t["epochs"] for t in out["trials"])
    assert all(t["epochs"] == 6 for t in complete)
    assert json.loads((tmp_path / "tune.json").read_text()) == out
    # the same command again: nothing left to run
    assert tune(tmp_path, ["seed=0"], _quadratic_runner(calls), settings)["trials"] == out["trials"]
    assert len(calls) == 6
    with pytest.raises(Exception, match="holds a study of other overrides"):
        tune(tmp_path, ["seed=1"], _quadratic_runner(calls), settings)


def test_tune_resumes_a_trial_left_running_with_its_value(tmp_path):
    study = optuna.create_study(
        study_name="torchrl-bv", storage=f"sqlite:///{tmp_path / 'optuna.db'}"
    )
    study.set_user_attr("overrides", ["seed=0"])
    killed = study.ask()
    killed.suggest_float("loss.alpha", 0.0, 1.0)  # the killed process had drawn this
    drawn = killed.params["loss.alpha"]
    calls = []
    out = tune(tmp_path, ["seed=0"], _quadratic_runner(calls), TuneSettings(trials=2))
    assert calls[0] == drawn and len(calls) == 2
    assert out["trials"][0]["state"] == "complete" and out["trials"][0]["loss.alpha"] == drawn


def test_tune_cli_on_a_smoke_dataset(cli, datasets, tmp_path):
    args = [
        "tune",
        tmp_path / "tune",
        "--trials",
        "2",
        "recipe=lunar_lander/spmo",
        f"dataset.path={datasets['lunar_lander']}",
        "profile=smoke",
    ]
    status, out, err = cli(*args)
    assert status == 0, err
    summary = json.loads((tmp_path / "tune" / "tune.json").read_text())
    assert [t["state"] for t in summary["trials"]] == ["complete", "complete"]
    for trial in summary["trials"]:
        run = tmp_path / "tune" / f"trial_{trial['number']:03d}"
        cfg = OmegaConf.load(run / "config.yaml")
        assert cfg.loss.alpha == pytest.approx(trial["loss.alpha"])
        val_meta = [
            float(line.split(",")[1])
            for line in (run / "logs/train/scalars/val_meta.csv").read_text().split()
        ]
        assert trial["value"] == pytest.approx(sum(val_meta[-5:]) / len(val_meta[-5:]))
    assert f"best: loss.alpha={summary['best']['loss.alpha']:.6g}" in out
    status, _, err = cli(*args[:3], "3", *args[4:])  # one more trial, the same overrides
    assert status == 0, err
    summary = json.loads((tmp_path / "tune" / "tune.json").read_text())
    assert len(summary["trials"]) == 3
    status, _, err = cli("tune", tmp_path / "tune", "--trials", "3", "recipe=lunar_lander/mean")
    assert status == 2 and "holds a study of other overrides" in err and "Traceback" not in err


# ---------------------------------------------------------------------------- report


def _grid_runs(tmp_path, fake_run_factory):
    tracked = {
        "w0": {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 0.0},
        "w1": {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 1.0},
    }
    for seed in (0, 1):
        for alpha in (0.0, 0.5, 1.0):
            j0, j1 = 1.0 + alpha + seed, 5.0 - 2 * alpha + seed  # eq. 17 at w = 0 and 1
            fake_run_factory(
                tmp_path / f"grid/a{alpha}_s{seed}",
                label="SPMO",
                meta=False,
                w=0.5,
                seed=seed,
                scalars={
                    "val_meta": [0.5 * (j0 + j1)] * 3,
                    "val_w0": [j0] * 3,
                    "val_w1": [j1] * 3,
                    "train_mean_branch": [1 - alpha] * 3,
                },
                test={
                    "meta_objective": 0.5 * (j0 + j1),
                    "meta_objective_w0": j0,
                    "meta_objective_w1": j1,
                },
                extra_cfg={"loss": {"alpha": alpha}, "val_objectives": tracked},
            )
        for lr, name in ((DEFAULT_META_LR, "mo"), (0.0, "frozen")):
            fake_run_factory(
                tmp_path / f"{name}/s{seed}",
                label="SPMO+MO",
                w=0.25,
                seed=seed,
                scalars={"alpha_mean": [0.6] * 3, "val_meta": [2.0 + seed] * 3},
                test={"meta_objective": 2.5 + seed},
                extra_cfg={"meta": {"optimizer": {"lr": lr}}, "loss": {"alpha": 0.5}},
            )
    return tmp_path


def test_report_groups_fixed_alpha_runs_by_alpha_and_scores_them_at_any_w(
    tmp_path, fake_run_factory
):
    root = _grid_runs(tmp_path, fake_run_factory)
    conditions = summarise(group_runs(find_runs(root)), last_epochs=2)
    names = [c.method for c in conditions]
    assert names == ["SPMO alpha=0", "SPMO alpha=0.5", "SPMO alpha=1", "SPMO+MO", "SPMO+MO frozen"]
    assert all(len(c.runs) == 2 for c in conditions)
    run = next(r for r in find_runs(root) if r.alpha == 0.5 and r.seed == 1)
    # w = 0.25 from the tracked w = 0 and w = 1: 0.75 * 2.5 + 0.25 * 5.0
    assert score(run, ("w", 0.25, "utopia", None), "val") == pytest.approx(0.75 * 2.5 + 0.25 * 5.0)
    assert score(run, ("w", 0.25, "utopia", None), "test") == pytest.approx(0.75 * 2.5 + 0.25 * 5.0)
    assert math.isnan(score(run, ("w", 0.25, "none", None), "val"))  # another shift: not scorable
    assert math.isnan(score(run, ("H", 10.0, "utopia", 256), "val"))
    (panel,) = grid_panels(conditions, last_epochs=2)
    assert panel.setting == "w=0.25" and [c.method for c, *_ in panel.meta] == [
        "SPMO+MO",
        "SPMO+MO frozen",
    ]
    alphas = [p[0] for p in panel.grid["SPMO"]]
    means = [p[1][0] for p in panel.grid["SPMO"]]
    expected = [0.75 * (1 + a + 0.5) + 0.25 * (5 - 2 * a + 0.5) for a in alphas]
    assert alphas == [0.0, 0.5, 1.0] and means == pytest.approx(expected)
    out = make_report(root, last_epochs=2)
    text = (out / "report.md").read_text()
    assert "## Grid search over fixed alpha" in text
    assert "| SPMO grid's best alpha per seed | 2 | 0: 0, 1: 0 |" in text
    assert (out / "grid_lunar_lander_w_0_25.png").is_file()
    assert (out / "branch_share_lunar_lander.png").is_file()


def test_grid_compares_a_meta_optimised_method_only_with_its_own_loss(tmp_path, fake_run_factory):
    root = _grid_runs(tmp_path, fake_run_factory)  # an SPMO grid, SPMO+MO and frozen
    for seed in (0, 1):  # IDMO+MO at the same w: there is no IDMO grid
        fake_run_factory(
            tmp_path / f"idmo/s{seed}",
            label="IDMO+MO",
            w=0.25,
            seed=seed,
            scalars={"alpha_mean": [0.2] * 3, "val_meta": [9.0] * 3},
            test={"meta_objective": 9.0},
        )
    conditions = summarise(group_runs(find_runs(root)), last_epochs=2)
    (panel,) = grid_panels(conditions, last_epochs=2)
    assert [c.method for c, *_ in panel.meta] == ["IDMO+MO", "SPMO+MO", "SPMO+MO frozen"]
    assert panel.own_grid == [None, "SPMO", "SPMO"]
    assert [c.method for c in panel.not_compared] == ["IDMO+MO"]
    text = (make_report(root, last_epochs=2) / "report.md").read_text()
    grid_md = text.split("## Grid search")[1].split("## Figures")[0]
    assert "| IDMO+MO |" not in grid_md  # not a row beside the SPMO grid
    assert "| SPMO+MO | 2 | 0.6 ± 0 |" in grid_md
    assert (
        "Not compared (no fixed-alpha grid of their own loss and settings in this report): IDMO+MO."
        in grid_md
    )


def test_default_meta_lr_is_the_recipes():
    from importlib.resources import files

    train = OmegaConf.load(files("torchrl_bv.recipes") / "train.yaml")
    assert train.meta.optimizer.lr == DEFAULT_META_LR


def test_open_loop_tracked_objective_matches_a_direct_call():
    from torchrl_bv.data.synthetic import example_transitions

    data = example_transitions(num_episodes=4, episode_length=20)
    model = GaussianWorldModel(8, 2, hidden_sizes=(8,)).fit_normalizer(data)
    objective = OpenLoopNLL(1, num_sequences=16)
    trainer = FixedAlphaTrainer(MeanNLLLoss(model), val_objectives={"h1": objective})
    stats = trainer.train_epoch(data, data)
    with torch.no_grad():
        assert stats["val_h1"] == pytest.approx(float(objective(model, data)))


def test_bench_search_cost_ratio_by_hand(tmp_path, fake_run_factory):
    import subprocess
    import sys
    from pathlib import Path

    tracked = {
        "w0": {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 0.0},
        "w1": {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 1.0},
    }
    study = tmp_path / "study"
    for seed in (0, 1):
        for alpha in (0.0, 0.5, 1.0):
            j = 3.0 - alpha + 2 * seed  # best alpha 1 with J = 2 + 2 seed: sd of best = sqrt(2)
            fake_run_factory(
                study / f"ll_grid/a{alpha}_s{seed}",
                label="SPMO",
                meta=False,
                seed=seed,
                scalars={"val_meta": [j] * 4, "val_w0": [j] * 4, "val_w1": [j] * 4},
                test={"meta_objective": j, "meta_objective_w0": j, "meta_objective_w1": j},
                extra_cfg={"loss": {"alpha": alpha}, "val_objectives": tracked},
            )
            results = json.loads((study / f"ll_grid/a{alpha}_s{seed}/results.json").read_text())
            results.update(epochs=4, train_seconds=10.0)
            (study / f"ll_grid/a{alpha}_s{seed}/results.json").write_text(json.dumps(results))
        # twins: trailing 2-epoch mean of val_meta reaches 2 + 2 seed + sqrt(2) at epoch 2
        curve = [9.0, 5.0, 2.0 + 2 * seed, 2.0 + 2 * seed]
        run = fake_run_factory(
            study / f"ll_weighted/s{seed}",
            label="SPMO+MO",
            seed=seed,
            scalars={"alpha_mean": [0.6] * 4, "val_meta": curve},
            test={"meta_objective": 2.5},
            extra_cfg={"meta": {"num_samples": 1, "optimizer": {"lr": 1e-4}}},
        )
        results = json.loads((run / "results.json").read_text())
        results.update(epochs=4, train_seconds=16.0)
        (run / "results.json").write_text(json.dumps(results))
    script = Path(__file__).parents[1] / "benchmarks" / "bench_search_cost.py"
    out = subprocess.run(
        [
            sys.executable,
            str(script),
            str(study),
            "--last",
            "2",
            "--json",
            str(tmp_path / "r.json"),
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "grid's best alpha per seed 0: 1 (J 2), 1: 1 (J 4)" in out
    report = json.loads((tmp_path / "r.json").read_text())
    rows = report["settings"][0]["methods"]["twins: SPMO+MO"]
    # trailing 2-epoch means, seed 0: 9, 7, 3.5, 2 against 2 + sqrt(2): epoch 3 (8 of 12
    # model-epochs, 2 twins); seed 1: 9, 7, 4.5 against 4 + sqrt(2): epoch 2 (6 of 12)
    assert rows["0"]["reach"] == 3 and rows["1"]["reach"] == 2
    assert rows["0"]["strict_reach"] == 3 and rows["1"]["strict_reach"] == 3  # 4.5 > 4
    assert rows["0"]["epoch_ratio"] == pytest.approx(8 / 12)
    assert rows["1"]["wall_ratio"] == pytest.approx(16.0 * 3 / 4 / 30.0)
    assert "| 2/2 | 2/2 | 0.583 | 0.467 | 2/2 | 2/2 | 0.667 | 0.533" in out


def test_bench_search_cost_on_the_paper_layout_each_loss_against_its_own_grid(
    tmp_path, fake_run_factory
):
    """``OUT/paper/<env>/``: SPMO+MO against the SPMO grid, IDMO+MO against IDMO's."""
    import subprocess
    import sys
    from pathlib import Path

    tracked = {
        "w0": {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 0.0},
        "w1": {"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 1.0},
    }
    ll = tmp_path / "OUT" / "paper" / "lunar_lander"

    def finish(run, seconds):
        results = json.loads((run / "results.json").read_text())
        results.update(epochs=4, train_seconds=seconds)
        (run / "results.json").write_text(json.dumps(results))

    # SPMO grid: J = 3 - alpha + 2 seed (best alpha 1, J 2 + 2 seed, sd sqrt(2)), 10 s a run;
    # IDMO grid: J = 1 + alpha + seed (best alpha 0, J 1 + seed, sd sqrt(1/2)), 5 s a run
    grids = {"SPMO": (lambda a, s: 3.0 - a + 2 * s, 10.0), "IDMO": (lambda a, s: 1.0 + a + s, 5.0)}
    for family, (objective, seconds) in grids.items():
        for seed in (0, 1):
            for alpha in (0.0, 0.5, 1.0):
                j = objective(alpha, seed)
                run = fake_run_factory(
                    ll / f"grid/{family.lower()}/seed={seed}/alpha={alpha:g}",
                    label=family,
                    meta=False,
                    seed=seed,
                    scalars={"val_meta": [j] * 4, "val_w0": [j] * 4, "val_w1": [j] * 4},
                    test={"meta_objective": j, "meta_objective_w0": j, "meta_objective_w1": j},
                    extra_cfg={"loss": {"alpha": alpha}, "val_objectives": tracked},
                )
                finish(run, seconds)
    curves = {  # val_meta per epoch
        "SPMO+MO": lambda s: [9.0, 5.0, 2.0 + 2 * s, 2.0 + 2 * s],
        "IDMO+MO": lambda s: [9.0, 3.0, 1.0 + s, 1.0 + s],
    }
    for method, curve in curves.items():
        for seed in (0, 1):
            run = fake_run_factory(
                ll / f"weighted/{method}/w=0.5,seed={seed}",
                label=method,
                seed=seed,
                scalars={"alpha_mean": [0.6] * 4, "val_meta": curve(seed)},
                test={"meta_objective": 2.5},
                extra_cfg={"meta": {"num_samples": 1}},
            )
            finish(run, 16.0)
    script = Path(__file__).parents[1] / "benchmarks" / "bench_search_cost.py"
    out = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "OUT"), "--last", "2"]
        + ["--json", str(tmp_path / "r.json")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["layout"] == "paper"  # no OUT/ll_grid: read as the paper layout
    settings = {e["setting"]: e for e in report["settings"]}
    assert sorted(settings) == ["w=0.5, IDMO grid", "w=0.5, SPMO grid"]
    spmo, idmo = settings["w=0.5, SPMO grid"], settings["w=0.5, IDMO grid"]
    assert list(spmo["methods"]) == ["twins: SPMO+MO"]
    assert list(idmo["methods"]) == ["twins: IDMO+MO"]
    assert idmo["grid"]["best_alpha"] == {"0": 0.0, "1": 0.0}
    assert idmo["grid"]["sd_of_best"] == pytest.approx(0.5**0.5)
    # SPMO+MO as in the scaled-down test: reach at epochs 3 and 2
    rows = spmo["methods"]["twins: SPMO+MO"]
    assert rows["0"]["reach"] == 3 and rows["1"]["reach"] == 2
    assert rows["0"]["epoch_ratio"] == pytest.approx(8 / 12)
    # IDMO+MO, trailing 2-epoch means 9, 6, 2 + s/2, 1 + s against 1 + s + sqrt(1/2): seed 0
    # reaches at epoch 3 (2 > 1.71; against the SPMO grid's 3.41 it would be epoch 2), seed 1
    # at epoch 2 (2.5 <= 2.71); cost 2 twins x 4 of 12 model-epochs, 16 s x 3/4 of 15 s
    rows = idmo["methods"]["twins: IDMO+MO"]
    assert rows["0"]["reach"] == 3 and rows["1"]["reach"] == 2
    assert rows["0"]["epoch_ratio"] == pytest.approx(8 / 12)
    assert rows["1"]["wall_ratio"] == pytest.approx(16.0 * 3 / 4 / 15.0)
    assert "lunar_lander (paper layout): IDMO grid of 3 fixed alphas" in out.stdout
    # the scaled-down layout asked for where there is none: one line, no traceback
    bad = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "OUT"), "--layout", "scaled"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode != 0 and "ll_grid: no finished grid runs" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_bench_study_cost_reads_the_study_scale_from_study_sh():
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "benchmarks"
    sys.path.insert(0, str(root))
    try:
        import bench_study_cost
    finally:
        sys.path.remove(str(root))
    # benchmarks/study.sh: LL=(dataset.size=20000 train.epochs=60), PP=(dataset.size=10000
    # train.epochs=20), SEEDS=3; ll_grid: the preset's 11 alphas, pp_grid: its own 5
    ll, pp = (bench_study_cost.study_settings(grid) for grid in ("ll", "pp"))
    assert (ll["size"], ll["epochs"], ll["seeds"]) == (20000, 60, 3)
    assert ll["alphas"] == [i / 10 for i in range(11)]
    assert (pp["size"], pp["epochs"], pp["seeds"]) == (10000, 20, 3)
    assert pp["alphas"] == [0.0, 0.25, 0.5, 0.75, 1.0]
    splits = bench_study_cost.synthetic_splits("predator_prey", 1000, [0.7, 0.21, 0.09])
    assert splits.train.shape[0] == 700 and splits.validation.shape[0] == 210
    assert splits.train["adversary", "observation"].shape == (700, 3, 16)
