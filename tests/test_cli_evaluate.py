"""``torchrl-bv evaluate``: closed-loop MPC episodes of trained runs, resumable, refused cleanly."""

import json
import math
import shutil

import pytest

TINY = (  # a planner small enough for a test: 2 imagined steps x 1 iteration per real step
    "planner.horizon=2",
    "planner.population=6",
    "planner.iterations=1",
    "planner.elites=2",
    "max_steps=12",
    "progress=false",
)
TIMING = ("wall_seconds", "planning_seconds", "planning_cpu_seconds")


def _finite_numbers(obj, where=""):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _finite_numbers(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _finite_numbers(v, f"{where}[{i}]")
    elif isinstance(obj, float):
        assert math.isfinite(obj), where


def _untimed(episodes):
    return [{k: v for k, v in e.items() if k not in TIMING} for e in episodes]


@pytest.fixture(scope="module")
def trained(tmp_path_factory, datasets):
    """A smoke run of each environment (2 epochs), trained once for the module."""
    from torchrl_bv.cli import main

    root = tmp_path_factory.mktemp("runs")
    runs = {}
    for env, recipe in (
        ("lunar_lander", "lunar_lander/mean"),
        ("predator_prey", "predator_prey/spmo_mo"),
    ):
        run = root / env
        status = main(
            [
                "train",
                f"recipe={recipe}",
                "profile=smoke",
                f"dataset.path={datasets[env]}",
                f"hydra.run.dir={run}",
            ]
        )
        assert status == 0
        runs[env] = run
    return runs


def test_evaluate_writes_finite_numbers_and_resumes_per_episode(cli, tmp_path, trained):
    run = tmp_path / "run"
    shutil.copytree(trained["lunar_lander"], run)
    status, out, err = cli("evaluate", run, "episodes=2", *TINY, "yardsticks=[heuristic,random]")
    assert status == 0, err
    record = json.loads((run / "evaluation.json").read_text())
    _finite_numbers(record)
    assert record["method"] == "Mean" and record["settings"]["planner"]["horizon"] == 2
    assert [e["seed"] for e in record["episodes"]] == [1000, 1001]
    for e in record["episodes"]:
        assert e["steps"] <= 12 and e["model_calls_per_step"] == 2 and e["model_batch"] == 6
        assert e["model_open_loop_nll_h1"] is not None
        assert sum(e[k] for k in ("landed", "crashed", "out_of_bounds", "timeout")) == 1
    summary = record["summary"]
    assert summary["episodes"] == 2 and 0 <= summary["success_rate"] <= 1
    assert summary["planning_cpu_seconds_per_step"] > 0
    yardsticks = {p.parent.name: p for p in (run / "yardsticks").rglob("evaluation.json")}
    assert sorted(yardsticks) == ["heuristic", "random"]
    heuristic = json.loads(yardsticks["heuristic"].read_text())
    assert [e["seed"] for e in heuristic["episodes"]] == [1000, 1001]  # the same episodes

    # one more episode continues the file; a fresh three-episode run gives the same episodes
    status, _, err = cli("evaluate", run, "episodes=3", *TINY)
    assert status == 0, err
    resumed = json.loads((run / "evaluation.json").read_text())["episodes"]
    assert _untimed(resumed[:2]) == _untimed(record["episodes"])
    fresh = tmp_path / "fresh"
    shutil.copytree(trained["lunar_lander"], fresh)
    assert cli("evaluate", fresh, "episodes=3", *TINY)[0] == 0
    assert _untimed(json.loads((fresh / "evaluation.json").read_text())["episodes"]) == _untimed(
        resumed
    )

    # other settings are refused in one line, overwrite=true replaces the evaluation
    status, _, err = cli("evaluate", run, "episodes=3", *TINY, "planner.horizon=3")
    assert status == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "planner" in err and "overwrite=true" in err
    status, _, err = cli(
        "evaluate", run, "episodes=1", *TINY, "planner.horizon=3", "overwrite=true"
    )
    assert status == 0, err
    assert len(json.loads((run / "evaluation.json").read_text())["episodes"]) == 1


def test_evaluate_predator_prey_reports_captures(cli, tmp_path, trained):
    run = tmp_path / "pp"
    shutil.copytree(trained["predator_prey"], run)
    status, _, err = cli(
        "evaluate", run, "episodes=1", *TINY, "planner.name=mppi", "yardsticks=[heuristic,random]"
    )
    assert status == 0, err
    record = json.loads((run / "evaluation.json").read_text())
    _finite_numbers(record)
    episode = record["episodes"][0]
    assert episode["steps"] == 12 and isinstance(episode["capture"], bool)
    assert episode["model_calls_per_step"] == 2 and "capture_rate" in record["summary"]
    # 12 of simple_tag's 25 steps: the episode ran to max_steps without terminating
    assert episode["timeout"] is True and record["summary"]["timeout_rate"] == 1.0
    # issue #18: both yardsticks run on predator-prey (random ended in a traceback)
    for name in ("heuristic", "random"):
        path = run / "yardsticks" / "predator_prey" / name / "evaluation.json"
        yardstick = json.loads(path.read_text())
        assert yardstick["method"] == name and yardstick["settings"]["max_steps"] == 12
        assert [e["seed"] for e in yardstick["episodes"]] == [1000]
        assert "capture_rate" in yardstick["summary"]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("planner.name=ilqr", "planner.name: expected one of cem, mppi, cem_warm, got 'ilqr'."),
        ("planner.horizon=0", "planner.horizon: expected an integer >= 1, got 0."),
        ("planner.population=0", "planner.population: expected an integer >= 1, got 0."),
        ("planner.iterations=-1", "planner.iterations: expected an integer >= 1, got -1."),
        ("planner.elites=200", "planner.elites: expected at most population (100), got 200."),
        ("planner.temperature=0", "planner.temperature: expected a finite number > 0, got 0.0."),
    ],
)
def test_planner_options_are_refused_by_the_planner_check_naming_the_key(
    cli, tmp_path, fake_run_factory, override, message
):
    run = fake_run_factory(tmp_path / "run", test={"nll_mean": 1.0})
    status, _, err = cli("evaluate", run, "episodes=1", override)
    assert status == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert message in err


def test_evaluate_is_refused_in_one_line_without_a_model(cli, tmp_path, fake_run_factory):
    run = fake_run_factory(tmp_path / "no_model", test={"nll_mean": 1.0})  # no checkpoint
    status, _, err = cli("evaluate", run, "episodes=1")
    assert status == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "no trained model" in err and "checkpoints/last.pt" in err
    assert not (run / "evaluation.json").exists()
    status, _, err = cli("evaluate", tmp_path / "nowhere")
    assert status == 2 and "no such directory" in err
    status, _, err = cli("evaluate", run, "planner.elites=200")
    assert status == 2 and "planner.elites" in err
    status, _, err = cli("evaluate", run, "yardsticks=[pilot]")
    assert status == 2 and "yardsticks" in err
    status, _, err = cli("evaluate", run, "episodes=many")
    assert status == 2 and "episodes" in err and len(err.strip().splitlines()) == 1


def test_an_evaluation_written_before_action_repeat_existed_continues(tmp_path):
    from torchrl_bv.experiment.errors import RunDirectoryError
    from torchrl_bv.experiment.evaluate import _saved_episodes

    old_planner = {"name": "cem", "horizon": 10, "population": 100}
    path = tmp_path / "evaluation.json"
    record = {
        "settings": {"env": "lunar_lander", "planner": old_planner},
        "episodes": [{"episode": 0}],
    }
    path.write_text(json.dumps(record))
    now = {"env": "lunar_lander", "planner": {**old_planner, "action_repeat": 1}}
    assert _saved_episodes(path, now, overwrite=False) == [{"episode": 0}]
    now["planner"]["action_repeat"] = 5  # another setting than the one those episodes flew
    with pytest.raises(RunDirectoryError, match="planner"):
        _saved_episodes(path, now, overwrite=False)
