"""Growing datasets (data/online.py) and the loop's exploration noise (trainers/online.py)."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical

import torchrl_bv.meta  # noqa: F401  (imports the trainers <-> meta cycle in its working order)
from torchrl_bv.data import DatasetMetadata, load_dataset
from torchrl_bv.data.errors import DatasetSchemaError
from torchrl_bv.data.online import (
    append_episodes,
    episode_split,
    online_record,
    online_splits,
    start_online_dataset,
)
from torchrl_bv.data.synthetic import example_transitions
from torchrl_bv.trainers.online import ExplorationNoise


def _start(tmp_path, episodes=6):
    meta = DatasetMetadata(env_name="lunar_lander", operator="example", seed=0)
    return start_online_dataset(tmp_path / "ds", example_transitions(num_episodes=episodes), meta)


def test_appended_episodes_get_new_ids_and_keep_their_rows(tmp_path):
    ds = _start(tmp_path)
    new = example_transitions(num_episodes=2, episode_length=[3, 4])
    new.set("episode", torch.tensor([7, 7, 7, 2, 2, 2, 2]))  # any ids: renumbered in order
    ds = append_episodes(ds, new, {"iteration": 0, "note": "x"})
    assert ds.data["episode"][-7:].tolist() == [6, 6, 6, 7, 7, 7, 7]
    assert torch.equal(ds.data["observation"][-7:], new["observation"])
    assert online_record(ds.metadata)["iterations"] == [
        {"episodes": 2, "first_episode": 6, "iteration": 0, "note": "x", "transitions": 7}
    ]
    assert load_dataset(ds.path).metadata.num_episodes == 8  # validated, checksummed


def test_an_invalid_append_leaves_the_dataset_as_it_was(tmp_path):
    ds = _start(tmp_path)
    before = (ds.path / "metadata.json").read_text()
    bad = example_transitions(num_episodes=1).exclude("action")
    with pytest.raises(DatasetSchemaError):
        append_episodes(ds, bad, {"iteration": 0})
    assert (ds.path / "metadata.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_a_new_episode_is_split_by_its_own_seeded_draw(tmp_path):
    ds = _start(tmp_path)
    for it in range(3):
        ds = append_episodes(ds, example_transitions(num_episodes=4, episode_length=2), {"i": it})
    record = online_record(ds.metadata)
    fractions = (0.5, 0.3, 0.2)
    splits = online_splits(ds.data, record, fractions=fractions, seed=5)
    for new_id in range(6, 18):
        u = np.random.default_rng([5, new_id]).random()
        expected = 0 if u < 0.5 else 1 if u < 0.8 else 2
        assert episode_split(new_id, fractions=fractions, seed=5) == expected
        assert new_id in splits[expected]["episode"].tolist()


def test_exploration_noise_draws_from_its_own_generator_only():
    gen = torch.Generator().manual_seed(3)
    noise = ExplorationNoise(Bounded(-1.0, 1.0, (2,)), 0.1, generator=gen)
    torch.manual_seed(0)
    out = noise(TensorDict(action=torch.full((2,), 0.5)))["action"]
    after = torch.rand(1)
    torch.manual_seed(0)
    assert torch.equal(torch.rand(1), after)  # the global generator was not touched
    expected = (0.5 + 0.1 * torch.randn(2, generator=torch.Generator().manual_seed(3))).clamp(-1, 1)
    assert torch.equal(out, expected)
    moves = ExplorationNoise(Categorical(5, (3,)), 0.25, generator=torch.Generator().manual_seed(1))
    actions = torch.stack(
        [moves(TensorDict(action=torch.zeros(3, dtype=torch.int64)))["action"] for _ in range(2000)]
    )
    changed = (actions != 0).double().mean()  # replaced with p = 0.25, then 0 with p = 1/5
    assert abs(float(changed) - 0.25 * 4 / 5) < 0.02
    assert ExplorationNoise(Bounded(-1.0, 1.0, (2,)), 0.0)(TensorDict(action=torch.ones(2)))[
        "action"
    ].tolist() == [1.0, 1.0]
