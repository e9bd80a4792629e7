"""``torchrl-bv mbrl``: online model-based RL smoke loops, refusals, and kill -9 then resume.

Tiny settings everywhere (a 16-unit model, a planner of 8 candidates over 3 steps, episodes
cut at a few steps), so that a loop of 2 iterations x 1 episode takes seconds.
"""

import json
import os
from pathlib import Path

import pytest
import torch

import torchrl_bv.meta  # noqa: F401  (imports the trainers <-> meta cycle in its working order)
from torchrl_bv.data import load_dataset
from torchrl_bv.data.keys import KEYS
from torchrl_bv.data.online import online_record, online_splits
from torchrl_bv.names import MBRL_FILE, ONLINE_KEYS

TINY = (
    "profile=smoke",
    "mbrl.iterations=2",
    "mbrl.episodes=1",
    "mbrl.epochs=1",
    "mbrl.initial_epochs=1",
    "planner.horizon=3",
    "planner.population=8",
    "planner.iterations=1",
    "planner.elites=2",
)
LUNAR = (
    "recipe=lunar_lander/spmo_mo",
    *TINY,
    "mbrl.initial_size=600",
    "mbrl.max_steps=12",
    "mbrl.noise=0.1",
    "planner.action_repeat=2",
    "model.hidden_sizes=[16]",
)
PREY = (
    "recipe=predator_prey/mean",
    *TINY,
    "mbrl.initial_size=0",
    "mbrl.initial_episodes=3",
    "mbrl.max_steps=6",
    "mbrl.noise=0.2",
    "model.groups.adversary.hidden_sizes=[16]",
)


def _records(run_dir):
    return json.loads((run_dir / MBRL_FILE).read_text())


def _episode_sets(splits):
    return [set(part.get(KEYS.episode).tolist()) for part in splits]


def _check_dataset(run_dir, env, records):
    dataset = load_dataset(run_dir / "dataset", env_name=env)  # validates, checksum included
    record = online_record(dataset.metadata)
    assert [it["iteration"] for it in record["iterations"]] == [0, 1]
    assert len(dataset) == record["initial_transitions"] + records[-1][ONLINE_KEYS.env_steps]
    assert records[-1][ONLINE_KEYS.transitions] == len(dataset)
    episode = dataset.data.get(KEYS.episode)
    assert bool((episode[1:] >= episode[:-1]).all())  # ordered by episode, ids unique
    assert int(torch.unique(episode).numel()) == dataset.metadata.num_episodes
    splits = online_splits(dataset.data, record, fractions=(0.7, 0.21, 0.09), seed=0)
    train, val, test = _episode_sets(splits)
    assert not (train & val or train & test or val & test)
    assert train | val | test == set(episode.tolist())
    # the episodes of the dataset after iteration 0 keep their split once iteration 1 is in
    first = record["initial_transitions"] + record["iterations"][0]["transitions"]
    before = _episode_sets(online_splits(dataset.data[:first], record, seed=0))
    assert all(b <= a for b, a in zip(before, (train, val, test)))
    return dataset


def test_lunar_lander_loop(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    status, out, err = cli(
        "mbrl", *LUNAR, f"dataset.path={datasets['lunar_lander']}", f"hydra.run.dir={run_dir}"
    )
    assert status == 0, err
    assert "2 iterations recorded" in out
    records = _records(run_dir)
    assert [r[ONLINE_KEYS.iteration] for r in records] == [0, 1]
    for key in ("success_rate", "crashed_rate", "out_of_bounds_rate", "return_mean"):
        assert all(0.0 <= r[key] <= 1.0 or key == "return_mean" for r in records), key
    steps = [r[ONLINE_KEYS.env_steps] for r in records]
    assert 0 < steps[0] < steps[1] <= 24  # cumulative, episodes of at most 12 steps
    assert [r[ONLINE_KEYS.epoch] for r in records] == [2, 3]  # 1 initial + 1 per iteration
    assert all(r[ONLINE_KEYS.model_nll_mean] is not None for r in records)
    assert all(0.0 < r[ONLINE_KEYS.alpha_mean] < 1.0 for r in records)
    _check_dataset(run_dir, "lunar_lander", records)
    # the CSV logs continue their epochs across the iterations
    alpha = (run_dir / "logs/train/scalars/alpha_mean.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in alpha] == ["0", "1", "2"]
    assert records[-1][ONLINE_KEYS.alpha_mean] == float(alpha[-1].split(",")[1])
    # one trainer for the whole run: the meta-policy took one step per epoch, all of them
    state = torch.load(run_dir / "checkpoints/last.pt", weights_only=True)
    assert state["epoch"] == 3
    assert state["trainer"]["meta_optimizer"]["state"][0]["step"] == 3


def test_predator_prey_loop_from_random_episodes(cli, tmp_path):
    run_dir = tmp_path / "run"
    status, _, err = cli("mbrl", *PREY, f"hydra.run.dir={run_dir}")
    assert status == 0, err
    records = _records(run_dir)
    for key in ("capture_rate", "captures_mean", "return_mean"):
        assert all(r[key] is not None for r in records), key
    assert [r[ONLINE_KEYS.env_steps] for r in records] == [6, 12]  # cut at 6 steps
    assert all(r[ONLINE_KEYS.alpha_mean] == 0.0 for r in records)  # Mean: alpha 0, fixed
    dataset = _check_dataset(run_dir, "predator_prey", records)
    record = online_record(dataset.metadata)
    assert dataset.metadata.operator == "random" and record["initial_episodes"] == 3
    assert record["initial_transitions"] == 18


def test_resume_extends_a_finished_run_and_skips_it_otherwise(cli, tmp_path):
    run_dir = tmp_path / "run"
    assert cli("mbrl", *PREY, f"hydra.run.dir={run_dir}")[0] == 0
    status, _, err = cli("mbrl", *PREY, f"hydra.run.dir={run_dir}")
    assert status == 2 and "resume=true" in err and len(err.strip().splitlines()) == 1
    assert cli("mbrl", run_dir)[0] == 0  # finished: skipped
    assert len(_records(run_dir)) == 2
    status, _, err = cli("mbrl", run_dir, "mbrl.iterations=3")
    assert status == 0, err
    assert [r[ONLINE_KEYS.iteration] for r in _records(run_dir)] == [0, 1, 2]
    status, _, err = cli("mbrl", run_dir, "mbrl.episodes=2")
    assert status == 2 and "mbrl.episodes was 1 and is now 2" in err


def test_resume_accepts_a_num_sequences_lowered_to_the_split(cli, tmp_path):
    # 600 transitions leave fewer validation windows than the 256 asked: check_horizon lowers
    # num_sequences and config.yaml records what was used; the same command must continue
    run_dir = tmp_path / "run"
    args = (*LUNAR, "meta_objective=open_loop", "meta_objective.horizon=3")
    assert cli("mbrl", *args, f"hydra.run.dir={run_dir}")[0] == 0
    assert "num_sequences: 256" not in (run_dir / "config.yaml").read_text()
    status, _, err = cli(
        "mbrl", *args, "resume=true", "mbrl.iterations=3", f"hydra.run.dir={run_dir}"
    )
    assert status == 0, err
    assert [r[ONLINE_KEYS.iteration] for r in _records(run_dir)] == [0, 1, 2]


@pytest.mark.parametrize(
    "overrides, message",
    [
        (("mbrl.iterations=0",), "mbrl.iterations: expected an integer >= 1, got 0."),
        (("mbrl.episodes=0",), "mbrl.episodes: expected an integer >= 1, got 0."),
        (("planner.population=4", "planner.elites=8"), "planner.elites: expected at most"),
        (("planner.name=cem", "planner.action_repeat=2"), "planner.action_repeat: only"),
        (("mbrl.noise=2.0",), "mbrl.noise: a probability for discrete actions"),
        (("split.by=transition",), "split.by: mbrl splits whole episodes"),
        (("+population.alpha=[0,1]",), "population: torchrl-bv mbrl trains one world model"),
    ],
)
def test_refusals_are_one_line_and_leave_nothing(cli, tmp_path, overrides, message):
    run_dir = tmp_path / "run"
    status, _, err = cli("mbrl", *PREY, *overrides, f"hydra.run.dir={run_dir}")
    assert status == 2, err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not run_dir.exists()


def test_a_dataset_of_the_other_environment_is_refused(cli, tmp_path, datasets):
    run_dir = tmp_path / "run"
    status, _, err = cli(
        "mbrl", *LUNAR, f"dataset.path={datasets['predator_prey']}", f"hydra.run.dir={run_dir}"
    )
    assert status == 2 and "predator_prey" in err and "lunar_lander" in err, err
    assert len(err.strip().splitlines()) == 1 and not run_dir.exists()


# ---------------------------------------------------------------- kill -9, then resume


def _run_killable(point, args, cwd, killed=True):
    from _kill_at import spawn

    pid = spawn(point, [str(a) for a in args], cwd=cwd, env={"TORCHRL_BV_CACHE": f"{cwd}/cache"})
    _, status = os.waitpid(pid, 0)
    log = (Path(cwd) / "child.out").read_text() if (Path(cwd) / "child.out").exists() else ""
    if killed:
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == 9, (point, status, log[-2000:])
    else:
        assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, log[-2000:]


def _without_timing(value):
    if isinstance(value, dict):
        return {k: _without_timing(v) for k, v in value.items() if k not in ONLINE_KEYS.timing}
    if isinstance(value, list):
        return [_without_timing(v) for v in value]
    return value


def _same_state(a, b):
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same_state(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same_state(x, y) for x, y in zip(a, b))
    return a == b or (a != a and b != b)  # NaN statistics


def _metadata(run_dir):
    return json.loads((run_dir / "dataset/metadata.json").read_text())


def _checkpoint(run_dir):
    """``last.pt`` without what names the run's directory or the process.

    The fingerprint's config holds ``dataset.cache_dir`` (below the test's directory), the
    logger its directory; Python's ``random`` is seeded by no one and used by no one in
    training, so its state is whatever the process started with.
    """
    state = torch.load(run_dir / "checkpoints/last.pt", weights_only=True)
    del state["fingerprint"]["config"], state["logger"]["log_dir"], state["rng"]["python"]
    return state


def _kill_args(run_dir, datasets):
    return ("mbrl", *LUNAR, f"dataset.path={datasets['lunar_lander']}", f"hydra.run.dir={run_dir}")


@pytest.fixture(scope="module")
def unbroken_mbrl(tmp_path_factory, datasets):
    root = tmp_path_factory.mktemp("unbroken_mbrl")
    run_dir = root / "run"
    _run_killable("none", _kill_args(run_dir, datasets), root, killed=False)
    return run_dir


# datasets written: 1 the starting data, 2 iteration 0's append, 3 iteration 1's;
# checkpoints: 1 after the initial epoch, 2 after iteration 0, 3 after iteration 1
# value: the kill points, then what the last kill left (records in mbrl.json, iterations in
# the dataset, or "aside": the old dataset moved aside, the new one not yet in place)
KILLS = {
    "while writing iteration 1's episodes": (["save-dataset:3"], (1, 1)),
    "between the two renames of iteration 1's append": (["swap-dataset:3"], (1, "aside")),
    "while training iteration 1 (its episodes appended)": (["rename:last.pt:3"], (1, 2)),
    "between the iterations (iteration 0's record)": (["half:mbrl.json:1"], (0, 1)),
    "twice: the initial epoch, then iteration 0's append": (
        ["before-checkpoint", "save-dataset:1"],
        (0, 0),
    ),
}


def _left(run_dir):
    records = len(_records(run_dir)) if (run_dir / MBRL_FILE).is_file() else 0
    if not (run_dir / "dataset").exists():
        assert list(run_dir.glob(".dataset.replaced-*"))
        return records, "aside"
    return records, len(online_record(_metadata_of(run_dir))["iterations"])


def _metadata_of(run_dir):
    from torchrl_bv.data import DatasetMetadata

    return DatasetMetadata.from_json((run_dir / "dataset/metadata.json").read_text())


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd (Linux)")
@pytest.mark.parametrize("kills, left", list(KILLS.values()), ids=list(KILLS))
def test_kill_then_resume_equals_the_unbroken_run(
    cli, tmp_path, datasets, unbroken_mbrl, kills, left
):
    run_dir = tmp_path / "run"
    _run_killable(kills[0], _kill_args(run_dir, datasets), tmp_path)
    for point in kills[1:]:
        _run_killable(point, ("mbrl", run_dir), tmp_path)
    assert _left(run_dir) == left
    status, _, err = cli("mbrl", run_dir)
    assert status == 0, err
    assert _without_timing(_records(run_dir)) == _without_timing(_records(unbroken_mbrl))
    a = load_dataset(run_dir / "dataset", env_name="lunar_lander")
    b = load_dataset(unbroken_mbrl / "dataset", env_name="lunar_lander")
    assert a.metadata.checksum == b.metadata.checksum  # the same episodes, bit for bit
    meta_a, meta_b = (_metadata(d) for d in (run_dir, unbroken_mbrl))
    assert _without_timing(meta_a) == _without_timing(meta_b)
    assert _same_state(_checkpoint(run_dir), _checkpoint(unbroken_mbrl))
    for csv in sorted((unbroken_mbrl / "logs/train/scalars").glob("*.csv")):
        assert (run_dir / "logs/train/scalars" / csv.name).read_bytes() == csv.read_bytes()
    leftovers = [p.name for p in run_dir.rglob(".*") if p.name not in (".lock", ".hydra")]
    assert not [p for p in leftovers if not p.startswith(".hydra")], leftovers
