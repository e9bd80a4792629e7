"""`torchrl-bv collect` writes the dataset `train` looks up, with the recipe's operator."""

from torchrl_bv.data import load_dataset


def test_collect_into_the_cache_is_what_train_uses(cli, tmp_path):
    status, out, err = cli("collect", "predator_prey", "size=60", "seed=3", "progress=false")
    assert status == 0, err
    cached = sorted((tmp_path / "cache").iterdir())
    assert [p.name for p in cached if not p.name.startswith(".")] == [
        next(p.name for p in cached if p.name.startswith("predator_prey-n60-s3-"))
    ]
    ds = load_dataset(cached[-1], env_name="predator_prey")
    assert len(ds) >= 60 and ds.metadata.seed == 3
    assert ds.metadata.operator_params["edge_fraction"] == 0.9  # the recipe's value
    assert f"dataset written to {cached[-1]}" in out
    # whole episodes: more transitions than asked, and the line says how many
    assert (
        f"collected {len(ds):,} transitions ({ds.num_episodes:,} whole episodes; size=60 asked)"
        in out
    )

    # train finds that dataset (no second collection) because the cache name matches
    run_dir = tmp_path / "run"
    status, out, err = cli(
        "train",
        "recipe=predator_prey/mean",
        "profile=smoke",
        "dataset.size=60",
        "dataset.seed=3",
        f"hydra.run.dir={run_dir}",
    )
    assert status == 0, err
    assert "collecting" not in out + err
    assert (run_dir / "results.json").is_file()


def test_collect_to_a_directory_with_operator_parameters(cli, tmp_path):
    out_dir = tmp_path / "ll"
    status, out, err = cli(
        "collect",
        "lunar_lander",
        f"out={out_dir}",
        "size=300",
        "dataset.num_envs=2",
        "dataset.operator.reaction_delay=5",
        "progress=false",
    )
    assert status == 0, err
    meta = load_dataset(out_dir, env_name="lunar_lander").metadata
    assert meta.operator == "scripted" and meta.operator_params["reaction_delay"] == 5
    assert meta.collection["num_envs"] == 2
    status, _, err = cli("collect", "lunar_lander", f"out={out_dir}", "size=300")
    assert status == 2 and "already exists" in err
    status, _, err = cli(
        "collect", "lunar_lander", f"out={out_dir}", "dataset.operator.reaction_delay=-1"
    )
    assert status == 2 and "reaction_delay" in err and len(err.strip().splitlines()) == 1


def test_collect_keyboard_operator_headless(cli, tmp_path, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    out_dir = tmp_path / "flown"
    status, out, err = cli(
        "collect",
        "lunar_lander",
        "operator=keyboard",
        f"out={out_dir}",
        "size=40",
        "dataset.keyboard.fps=0",
        "progress=false",
    )
    assert status == 0, err
    meta = load_dataset(out_dir, env_name="lunar_lander").metadata
    assert meta.operator == "keyboard" and meta.operator_params["fps"] == 0
    assert meta.size >= 40


def test_collect_flags_are_shorthands(cli, tmp_path):
    status, out, err = cli(
        "collect", "predator_prey", "--out", "pp", "--size=30", "--seed", "4", "progress=false"
    )
    assert status == 0, err
    meta = load_dataset(tmp_path / "pp", env_name="predator_prey").metadata
    assert meta.seed == 4 and meta.size >= 30
    status, _, err = cli("collect", "predator_prey", "--out", "pp", "--size=30", "progress=false")
    assert status == 2 and "already exists" in err
    status, _, err = cli(
        "collect", "predator_prey", "--out", "pp", "--size=30", "--overwrite", "progress=false"
    )
    assert status == 0, err
