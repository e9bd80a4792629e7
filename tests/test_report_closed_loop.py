"""``torchrl-bv report`` picks up evaluation.json: a closed-loop table and figure per method."""

import json
import math
import statistics

import pytest
from matplotlib import image as mpimg

from torchrl_bv.report import make_report
from torchrl_bv.report.stats import t_quantile_975

SEEDS = (0, 1, 2)


def _episode(i, success, ret):
    return {
        "episode": i,
        "seed": 1000 + i,
        "return": ret,
        "steps": 100,
        "success": success,
        "crashed": not success,
        "out_of_bounds": False,
        "timeout": False,
        "final_distance": 0.1,
        "planning_cpu_seconds": 2.0,
        "model_calls_per_step": 30.0,
        "model_open_loop_nll_h10": 5.0,
    }


def _write(path, episodes, *, method, run_seed=None, policy="cem", env="lunar_lander"):
    from torchrl_bv.experiment.evaluate import summarise_episodes

    path.mkdir(parents=True, exist_ok=True)
    record = {
        "format": 1,
        "method": method,
        "settings": {"env": env, "policy": policy, "seed": 1000, "max_steps": 400},
        "summary": summarise_episodes(episodes),
        "episodes": episodes,
    }
    if run_seed is not None:
        record |= {"run_seed": run_seed, "setting": "H=10"}
    (path / "evaluation.json").write_text(json.dumps(record))


def test_report_tables_closed_loop_success_over_seeds(tmp_path, fake_run_factory):
    root = tmp_path / "sweep"
    success = {"Mean": (0.0, 0.5, 0.5), "SPMO+MO": (1.0, 0.5, 1.0)}  # per seed
    for method, rates in success.items():
        for seed, rate in zip(SEEDS, rates):
            run = fake_run_factory(
                root / method / f"seed={seed}",
                label=method,
                horizon=10,
                seed=seed,
                test={"nll_mean": 0.0},
            )
            episodes = [_episode(i, i < 2 * rate, 10.0 * seed + i) for i in range(2)]
            _write(run, episodes, method=method, run_seed=seed)
    yardstick = root / "yardsticks" / "lunar_lander" / "heuristic"
    _write(
        yardstick,
        [_episode(i, i != 1, 200.0 + i) for i in range(4)],
        method="heuristic",
        policy="heuristic",
    )
    out = make_report(root)
    md = (out / "report.md").read_text()
    section = md.split("## Closed loop", 1)[1]
    rows = {line.split(" | ")[1]: line for line in section.splitlines() if line.startswith("| ")}
    # SPMO+MO success per seed 1, 0.5, 1: mean 0.8333, CI t(2) * sd / sqrt(3)
    # (0.717), clipped to the rate's range [0, 1]: [0.116, 1]
    half = t_quantile_975(2) * statistics.stdev([1.0, 0.5, 1.0]) / math.sqrt(3)
    assert f"0.8333 [{2.5 / 3 - half:.3g}, 1]" in rows["SPMO+MO (H=10)"]
    assert "3 seeds x 2 episodes" in rows["SPMO+MO (H=10)"]
    # the heuristic: 3 of 4 episodes, CI over the episodes; no planning cost
    # (0.796 > 0.75: clipped at both ends)
    half = t_quantile_975(3) * statistics.stdev([1.0, 0.0, 1.0, 1.0]) / 2
    assert half > 0.75 and "0.75 [0, 1]" in rows["-"] and "4 episodes" in rows["-"]
    assert "| 20 ± 0 | 30 ± 0 |" in rows["Mean (H=10)"]  # 2 s planning over 100 steps: 20 ms
    figure = out / "closed_loop_lunar_lander.png"
    assert figure.is_file() and mpimg.imread(figure).shape[0] > 100
    assert "closed_loop_lunar_lander.png" in section
    stats = json.loads((out / "closed_loop.json").read_text())
    spmo = next(s for s in stats if s["method"] == "SPMO+MO")
    assert math.isclose(spmo["stats"]["success_rate"]["mean"], 2.5 / 3)
    assert spmo["stats"]["success_rate"]["n"] == 3


def test_report_without_evaluations_has_no_closed_loop_section(tmp_path, fake_run_factory):
    run = fake_run_factory(tmp_path / "run", test={"nll_mean": 0.0})
    out = make_report(run)
    assert "Closed loop" not in (out / "report.md").read_text()
    assert not list(out.glob("closed_loop*"))


def test_figure_shows_a_zero_rate_as_a_value_and_has_a_timeout_panel(tmp_path):
    """Issue #22: a rate of 0 was an empty panel, and timeouts were not drawn at all."""
    from torchrl_bv.report.evaluation import closed_loop_plot, find_evaluations, group_evaluations

    root = tmp_path / "sweep"
    for name, timeouts in (("heuristic", (True, True)), ("random", (False, True))):
        episodes = [_episode(i, False, -100.0) | {"crashed": False} for i in range(2)]
        for e, timeout in zip(episodes, timeouts):
            e["timeout"] = timeout
        _write(root / "yardsticks" / "lunar_lander" / name, episodes, method=name, policy=name)
    groups = group_evaluations(find_evaluations(root))
    fig = closed_loop_plot(groups, "lunar_lander")
    panels = {ax.get_title(): ax for ax in fig.axes}
    # final distance is in these files; final speed and steps to contact are not (no panel)
    assert list(panels) == [
        "success", "crash", "out of bounds", "timeout", "return", "distance to pad"
    ]  # fmt: skip
    for title in ("success", "crash", "out of bounds"):  # no episode: 0 for both groups
        ax = panels[title]
        assert [t.get_text() for t in ax.texts] == ["0.00", "0.00"], title
        marks = ax.collections[-1].get_offsets()  # a marker at every bar's end
        assert marks[:, 0].tolist() == [0.0, 0.0]
    assert [t.get_text() for t in panels["timeout"].texts] == ["1.00", "0.50"]
    assert [t.get_text() for t in panels["return"].texts] == ["-100", "-100"]


def test_predator_prey_table_has_the_registry_columns(tmp_path):
    episodes = [
        {"episode": i, "seed": i, "return": 10.0 * i, "steps": 25, "capture": i == 1,
         "capture_step": 7 if i == 1 else None, "captures": 2 * i, "timeout": True}
        for i in range(2)
    ]  # fmt: skip
    _write(
        tmp_path / "yardsticks" / "predator_prey" / "heuristic",
        episodes,
        method="heuristic",
        policy="heuristic",
        env="predator_prey",
    )
    from torchrl_bv.report.evaluation import closed_loop_section

    out = tmp_path / "report"
    out.mkdir()
    section = "\n".join(closed_loop_section(tmp_path, out)).split("### predator_prey", 1)[1]
    header, _, row = section.strip().splitlines()[:3]
    assert header.startswith(
        "| policy | method | n | capture | first capture step | captures | timeout | return |"
    )
    # capture 1 of 2: 0.5 ± 6.35 (t = 12.7 with n = 2) runs outside [0, 1], so the rate's
    # interval is clipped to its range; first capture step 7 (one value, no CI); captures are
    # a count (not clipped); timeout in every episode
    assert row.startswith("| heuristic | - | 2 episodes | 0.5 [0, 1] | 7 | 1 ± 12.7 | 1 ± 0 |")
    assert (out / "closed_loop_predator_prey.png").is_file()


def test_graded_lunar_lander_metrics_in_table_and_figure_and_older_files_still_read(tmp_path):
    """Issue #18: final distance, final speed and steps to leg contact beside success.

    The model's evaluation.json has the graded fields; an older one (before them) has only
    final_distance: its new cells read "-" and the report still builds.
    """
    from torchrl_bv.report.evaluation import closed_loop_plot, find_evaluations, group_evaluations

    root = tmp_path / "sweep"
    for seed, (speeds, airs) in enumerate((((0.1, 0.3), (50, 70)), ((0.2, 0.4), (60, 80)))):
        episodes = [
            _episode(i, False, -100.0) | {"final_speed": v, "air_steps": a}
            for i, (v, a) in enumerate(zip(speeds, airs))
        ]
        _write(root / f"seed={seed}", episodes, method="Mean", run_seed=seed)
    _write(root / "old", [_episode(0, False, -50.0)], method="Worst", run_seed=0)
    out = tmp_path / "report"
    out.mkdir()
    from torchrl_bv.report.evaluation import closed_loop_section

    section = "\n".join(closed_loop_section(root, out))
    header, _, *rows = [line for line in section.splitlines() if line.startswith("|")]
    titles = header.strip("| ").split(" | ")
    at = {t: titles.index(t) for t in ("distance to pad", "final speed", "steps to leg contact")}
    mean_row = next(r for r in rows if "Mean" in r).strip("| ").split(" | ")
    old_row = next(r for r in rows if "Worst" in r).strip("| ").split(" | ")
    # per-seed means 0.2 and 0.3 (speed), 60 and 70 (steps): CI t(1) * sd / sqrt(2)
    half = t_quantile_975(1) * statistics.stdev([0.2, 0.3]) / math.sqrt(2)
    assert mean_row[at["final speed"]] == f"0.25 ± {half:.3g}"
    half = t_quantile_975(1) * statistics.stdev([60.0, 70.0]) / math.sqrt(2)
    assert mean_row[at["steps to leg contact"]] == f"65 ± {half:.3g}"
    assert mean_row[at["distance to pad"]] == "0.1 ± 0"
    assert old_row[at["final speed"]] == "-" and old_row[at["steps to leg contact"]] == "-"
    assert old_row[at["distance to pad"]] == "0.1"
    stats = json.loads((out / "closed_loop.json").read_text())
    mean = next(s for s in stats if s["method"] == "Mean")["stats"]
    assert mean["final_speed_mean"]["mean"] == pytest.approx(0.25)
    assert mean["air_steps_mean"]["n"] == 2
    fig = closed_loop_plot(group_evaluations(find_evaluations(root)), "lunar_lander")
    panels = {ax.get_title(): ax for ax in fig.axes}
    assert list(panels)[-3:] == ["distance to pad", "final speed", "steps to leg contact"]
    assert panels["final speed"].get_xlabel() == "state units"
    assert [t.get_text() for t in panels["final speed"].texts] == ["0.25", "n/a"]
    assert (out / "closed_loop_lunar_lander.png").is_file()


def test_fixed_alpha_runs_are_grouped_per_alpha(tmp_path, fake_run_factory):
    """A grid over fixed alpha: one closed-loop row per alpha (the label of load_run)."""
    from torchrl_bv.report.evaluation import find_evaluations, group_evaluations

    root = tmp_path / "grid"
    for alpha in (0.0, 0.5):
        for seed in SEEDS[:2]:
            run = fake_run_factory(
                root / f"a{alpha}_s{seed}",
                label="SPMO",
                meta=False,
                horizon=10,
                seed=seed,
                test={"nll_mean": 0.0},
                extra_cfg={"loss": {"alpha": alpha}},
            )
            episodes = [_episode(0, False, -10.0 * alpha - seed)]
            _write(run, episodes, method="SPMO", run_seed=seed)
    groups = group_evaluations(find_evaluations(root))
    assert [(g.label, len(g.records)) for g in groups] == [
        ("SPMO alpha=0 (H=10)", 2),
        ("SPMO alpha=0.5 (H=10)", 2),
    ]
    assert [g.stats["return_mean"][0] for g in groups] == [-0.5, -5.5]
