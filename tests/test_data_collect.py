"""Collected datasets: layout, episode bookkeeping, faithfulness to the simulators, seeds."""

import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from torchrl_bv.data import (
    CollectionError,
    DatasetExistsError,
    PredatorPreyController,
    collect_lunar_lander,
    collect_predator_prey,
    get_schema,
    load_dataset,
)
from torchrl_bv.data.mpe import simple_tag

LL_SIZE, LL_ENVS = 600, 3
PP_SIZE = 300


@pytest.fixture(scope="module")
def lunar_lander(tmp_path_factory):
    path = tmp_path_factory.mktemp("ll") / "ds"
    collect_lunar_lander(path, size=LL_SIZE, seed=3, num_envs=LL_ENVS, progress=False)
    return load_dataset(path, env_name="lunar_lander")


@pytest.fixture(scope="module")
def predator_prey(tmp_path_factory):
    path = tmp_path_factory.mktemp("pp") / "ds"
    collect_predator_prey(path, size=PP_SIZE, seed=5, progress=False)
    return load_dataset(path, env_name="predator_prey")


def _leaf_layout(data):
    return {
        k: (tuple(data.get(k).shape[1:]), data.get(k).dtype)
        for k in data.keys(include_nested=True, leaves_only=True)
    }


def test_lunar_lander_layout(lunar_lander):
    data = lunar_lander.data
    n = data.shape[0]
    expected = {
        "observation": ((8,), torch.float32),
        "action": ((2,), torch.float32),
        ("next", "observation"): ((8,), torch.float32),
        ("next", "reward"): ((1,), torch.float32),
        ("next", "done"): ((1,), torch.bool),
        ("next", "terminated"): ((1,), torch.bool),
        ("next", "truncated"): ((1,), torch.bool),
        "episode": ((), torch.int64),
        "step": ((), torch.int64),
    }
    assert _leaf_layout(data) == expected
    assert expected == get_schema("lunar_lander").fields()
    # whole episodes: at least the requested size, less than one more episode
    longest = int(torch.unique(data["episode"], return_counts=True)[1].max())
    assert LL_SIZE <= n < LL_SIZE + longest
    assert lunar_lander.metadata.size == n
    assert bool((data["action"].abs() <= 1).all())


def test_predator_prey_layout(predator_prey):
    data = predator_prey.data
    expected = {
        ("adversary", "observation"): ((3, 16), torch.float32),
        ("adversary", "action"): ((3,), torch.int64),
        ("next", "adversary", "observation"): ((3, 16), torch.float32),
        ("next", "adversary", "reward"): ((3, 1), torch.float32),
        ("agent", "observation"): ((1, 14), torch.float32),
        ("agent", "action"): ((1,), torch.int64),
        ("next", "agent", "observation"): ((1, 14), torch.float32),
        ("next", "agent", "reward"): ((1, 1), torch.float32),
        ("next", "done"): ((1,), torch.bool),
        ("next", "terminated"): ((1,), torch.bool),
        ("next", "truncated"): ((1,), torch.bool),
        "episode": ((), torch.int64),
        "step": ((), torch.int64),
    }
    assert _leaf_layout(data) == expected
    # 25-step episodes: 300 steps are exactly 12 episodes, each truncated at step 24
    assert data.shape[0] == PP_SIZE and predator_prey.metadata.num_episodes == 12
    assert data["step"].max() == 24
    assert bool(data["next", "truncated"][data["step"] == 24].all())
    for group in ("adversary", "agent"):
        actions = data[group, "action"]
        assert actions.min() >= 1 and actions.max() <= 4  # the rules never choose no-op


@pytest.mark.parametrize("name", ["lunar_lander", "predator_prey"])
def test_episode_bookkeeping(name, request):
    data = request.getfixturevalue(name).data
    episode, step = data["episode"], data["step"]
    done = data["next", "done"].squeeze(-1)
    ids, counts = torch.unique_consecutive(episode, return_counts=True)
    # episodes contiguous, numbered 0..E-1 in order
    torch.testing.assert_close(ids, torch.arange(ids.numel()))
    starts = torch.cumsum(counts, 0) - counts
    expected_step = torch.arange(len(data)) - torch.repeat_interleave(starts, counts)
    torch.testing.assert_close(step, expected_step)
    # done exactly on the last transition of each episode
    last = torch.zeros_like(done)
    last[torch.cumsum(counts, 0) - 1] = True
    assert torch.equal(done, last)
    term, trunc = data["next", "terminated"].squeeze(-1), data["next", "truncated"].squeeze(-1)
    assert torch.equal(done, term | trunc)


@pytest.mark.parametrize(
    ("name", "keys"),
    [
        ("lunar_lander", [("observation",)]),
        ("predator_prey", [("adversary", "observation"), ("agent", "observation")]),
    ],
)
def test_next_observation_is_following_observation(name, keys, request):
    data = request.getfixturevalue(name).data
    same_episode = data["episode"][1:] == data["episode"][:-1]
    assert same_episode.sum() > 0
    for key in keys:
        nxt, cur = data.get(("next", *key))[:-1], data.get(key)[1:]
        torch.testing.assert_close(nxt[same_episode], cur[same_episode], rtol=0, atol=0)


def test_lunar_lander_replays_in_gymnasium(lunar_lander):
    """Re-flying the recorded actions from the recorded start reproduces the recorded states."""
    data = lunar_lander.data
    episode = data[data["episode"] == 0]
    env = gym.make("LunarLander-v3", continuous=True)

    # copy i of the vector env is seeded with seed + i (set_seed resets it, then the collector
    # resets again): find the copy and reset that produced episode 0
    def start_of(i):
        obs, _ = env.reset(seed=3 + i)
        for _ in range(3):
            if np.allclose(obs, episode["observation"][0].numpy()):
                return True
            obs, _ = env.reset()
        return False

    assert any(start_of(i) for i in range(LL_ENVS)), "no seeded copy starts episode 0"
    for t in range(len(episode)):
        obs, reward, terminated, truncated, _ = env.step(episode["action"][t].numpy())
        np.testing.assert_allclose(obs, episode["next", "observation"][t].numpy(), atol=1e-5)
        np.testing.assert_allclose(reward, float(episode["next", "reward"][t]), atol=1e-4)
        assert terminated == bool(episode["next", "terminated"][t])
    assert terminated or truncated


def test_predator_prey_replays_in_mpe2(predator_prey):
    data = predator_prey.data
    episode = data[data["episode"] == 0]
    env = simple_tag()[0].parallel_env(max_cycles=25)
    obs, _ = env.reset(seed=5)  # the wrapper's seeding reset; the collector resets once more
    obs, _ = env.reset()
    torch.testing.assert_close(
        torch.as_tensor(obs["agent_0"]), episode["agent", "observation"][0, 0]
    )
    for t in range(len(episode)):
        actions = {f"adversary_{i}": int(episode["adversary", "action"][t, i]) for i in range(3)}
        actions["agent_0"] = int(episode["agent", "action"][t, 0])
        obs, rewards, _, _, _ = env.step(actions)
        for i in range(3):
            torch.testing.assert_close(
                torch.as_tensor(obs[f"adversary_{i}"]),
                episode["next", "adversary", "observation"][t, i],
            )
        torch.testing.assert_close(
            torch.as_tensor(rewards["agent_0"], dtype=torch.float32),
            episode["next", "agent", "reward"][t, 0, 0],
        )


def test_recorded_actions_follow_the_controllers(predator_prey):
    data = predator_prey.data
    out = PredatorPreyController()(
        data.select(("adversary", "observation"), ("agent", "observation"))
    )
    assert torch.equal(out["adversary", "action"], data["adversary", "action"])
    assert torch.equal(out["agent", "action"], data["agent", "action"])


def test_predator_prey_agents_stay_inside(predator_prey):
    data = predator_prey.data
    for group in ("adversary", "agent"):
        pos = data[group, "observation"][..., 2:4].abs().max(-1).values
        # momentum carries agents a little past the 90% line before the edge rule turns them
        assert (pos <= 0.9).float().mean() > 0.75, group
        assert pos.max() < 1.35, group


def _tree_bytes(root: Path) -> dict:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    kwargs = dict(size=150, num_envs=2, progress=False)
    a = collect_lunar_lander(tmp_path / "a", seed=11, **kwargs)
    b = collect_lunar_lander(tmp_path / "b", seed=11, **kwargs)
    c = collect_lunar_lander(tmp_path / "c", seed=12, **kwargs)
    assert _tree_bytes(a) == _tree_bytes(b)
    assert load_dataset(a).metadata.checksum != load_dataset(c).metadata.checksum
    pa = collect_predator_prey(tmp_path / "pa", size=50, seed=1, progress=False)
    pb = collect_predator_prey(tmp_path / "pb", size=50, seed=1, progress=False)
    pc = collect_predator_prey(tmp_path / "pc", size=50, seed=2, progress=False)
    assert _tree_bytes(pa) == _tree_bytes(pb)
    assert _tree_bytes(pa) != _tree_bytes(pc)


def test_metadata_records_the_collection(lunar_lander):
    meta = lunar_lander.metadata
    assert (meta.env_id, meta.env_kwargs, meta.seed) == ("LunarLander-v3", {"continuous": True}, 3)
    assert meta.operator == "scripted" and meta.operator_params["class"] == "LunarLanderPilot"
    assert meta.operator_params["reaction_delay"] == 4
    assert meta.requested_size == LL_SIZE and meta.collection["num_envs"] == LL_ENVS
    assert {"torch", "torchrl", "tensordict", "gymnasium"} <= set(meta.versions)


def test_refuses_existing_output_before_collecting(tmp_path, monkeypatch):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(DatasetExistsError, match="taken: already exists"):
        collect_predator_prey(out, size=25, progress=False)
    # overwrite replaces datasets (or empty directories) only, never other files
    with pytest.raises(DatasetExistsError, match="taken: is a non-empty directory without"):
        collect_predator_prey(out, size=25, progress=False, overwrite=True)
    assert (out / "keep.txt").read_text() == "x"
    (out / "keep.txt").unlink()
    collect_predator_prey(out, size=25, progress=False, overwrite=True)
    collect_predator_prey(out, size=50, progress=False, overwrite=True)
    assert len(load_dataset(out)) == 50


def test_bad_requests(tmp_path):
    with pytest.raises(CollectionError, match="size: expected an integer >= 1, got 0"):
        collect_lunar_lander(tmp_path / "x", size=0)
    with pytest.raises(CollectionError, match="operator: expected 'scripted' or 'keyboard'"):
        collect_lunar_lander(tmp_path / "x", operator="autopilot")
    with pytest.raises(CollectionError, match=r"unknown field\(s\) \['delay'\]"):
        collect_lunar_lander(tmp_path / "x", operator_config={"delay": 3})
    with pytest.raises(CollectionError, match="reaction_delay: expected an integer >= 0"):
        collect_lunar_lander(tmp_path / "x", operator_config={"reaction_delay": -1})
    with pytest.raises(CollectionError, match=r"env_kwargs: unknown argument\(s\) \['speed'\]"):
        collect_predator_prey(tmp_path / "x", env_kwargs={"speed": 2})
    assert not (tmp_path / "x").exists()


def test_interrupted_collection_leaves_nothing(tmp_path, monkeypatch):
    calls = {"n": 0}
    original = PredatorPreyController.forward

    def failing(self, td):
        calls["n"] += 1
        if calls["n"] == 30:
            raise KeyboardInterrupt  # as if Ctrl-C mid-way
        return original(self, td)

    monkeypatch.setattr(PredatorPreyController, "forward", failing)
    with pytest.raises(KeyboardInterrupt):
        collect_predator_prey(tmp_path / "pp", size=100, progress=False)
    assert calls["n"] == 30
    assert os.listdir(tmp_path) == []


def test_stacked_wrapper_steps_exactly_like_torchrls(monkeypatch):
    from torchrl.envs import PettingZooWrapper

    from torchrl_bv.data.mpe import simple_tag_kwargs
    from torchrl_bv.data.pettingzoo import StackedPettingZooWrapper

    module, env_id = simple_tag()
    kwargs = {**simple_tag_kwargs(env_id, {}), "continuous_actions": False}
    options = dict(categorical_actions=True, use_mask=False, return_state=False, seed=7)
    rollouts = []
    for cls in (PettingZooWrapper, StackedPettingZooWrapper):
        env = cls(module.parallel_env(**kwargs), **options)
        # 120 steps: 4 episodes and 4 resets (every episode lasts 25 steps)
        rollouts.append(env.rollout(120, PredatorPreyController(), break_when_any_done=False))
        env.close()
    assert env.stacked
    torchrl_out, stacked_out = rollouts
    keys = sorted(torchrl_out.keys(True, True), key=str)
    assert keys == sorted(stacked_out.keys(True, True), key=str)
    for key in keys:
        a, b = torchrl_out.get(key), stacked_out.get(key)
        assert a.dtype == b.dtype and torch.equal(a, b), key
    assert int(torchrl_out["next", "done"].sum()) == 4


def test_predator_prey_worlds_stepped_together_are_seeded(tmp_path):
    kwargs = dict(size=100, num_envs=3, progress=False)
    a = collect_predator_prey(tmp_path / "a", seed=4, **kwargs)
    b = collect_predator_prey(tmp_path / "b", seed=4, **kwargs)
    one = collect_predator_prey(tmp_path / "one", seed=4, size=100, progress=False)
    assert _tree_bytes(a) == _tree_bytes(b)
    ds = load_dataset(a, env_name="predator_prey")
    assert ds.metadata.collection["num_envs"] == 3
    # the first whole episodes reaching 100 steps: the 3 worlds' first, then world 0's second
    assert len(ds) == 100 and ds.metadata.num_episodes == 4
    # the three worlds start differently, and none is the single world's stream
    first = ds.data[ds.data["step"] == 0]["agent", "observation"]
    assert len({tuple(x.flatten().tolist()) for x in first[:3]}) == 3
    assert load_dataset(one).metadata.checksum != ds.metadata.checksum
    # every recorded action is the controllers' (batched over the worlds)
    out = PredatorPreyController()(
        ds.data.select(("adversary", "observation"), ("agent", "observation"))
    )
    assert torch.equal(out["adversary", "action"], ds.data["adversary", "action"])
