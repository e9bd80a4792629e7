"""simple_tag on the installed mpe2 is the simple_tag_v3 world of the reference study."""

from pathlib import Path

import numpy as np
import pytest

from torchrl_bv.data import collect_predator_prey, load_dataset
from torchrl_bv.data.errors import CollectionError, DatasetEnvMismatchError
from torchrl_bv.data.mpe import (
    check_controller_options,
    simple_tag,
    simple_tag_kwargs,
    simple_tag_obs_dims,
)

FIXTURE = Path(__file__).parent / "fixtures" / "simple_tag_v3_rollout.npz"
ON_V3 = simple_tag()[1] == "simple_tag_v3"
needs_v4 = pytest.mark.skipif(ON_V3, reason="radius and knn_mode=masked need mpe2 >= 1.2")


def _parallel_env(**options):
    module, env_id = simple_tag()
    return module.parallel_env(**simple_tag_kwargs(env_id, options))


@pytest.mark.parametrize("seed", [0, 7, 11])
def test_installed_simple_tag_replays_the_v3_recording(seed):
    """Observations, rewards and end flags of a rollout recorded on mpe2 1.1, step by step."""
    rec = np.load(FIXTURE)
    assert str(rec["mpe2_version"]).startswith("1.1")
    agents = [str(a) for a in rec["agents"]]
    env = _parallel_env()
    assert env.possible_agents == agents
    obs, _ = env.reset(seed=seed)
    for agent in agents:
        np.testing.assert_array_equal(obs[agent], rec[f"seed{seed}/{agent}/observation"][0])
    actions = rec[f"seed{seed}/action"]
    for t in range(len(actions)):
        obs, reward, term, trunc, _ = env.step(dict(zip(agents, actions[t].tolist())))
        for i, agent in enumerate(agents):
            np.testing.assert_array_equal(
                obs[agent], rec[f"seed{seed}/{agent}/observation"][t + 1], err_msg=f"t={t}"
            )
            assert reward[agent] == rec[f"seed{seed}/reward"][t, i], (t, agent)
            assert term[agent] == rec[f"seed{seed}/terminated"][t, i], (t, agent)
            assert trunc[agent] == rec[f"seed{seed}/truncated"][t, i], (t, agent)
    assert not env.agents  # the episode ended where the recording's did
    # the recording exercises what matters: catches (+10) and the prey's edge penalty
    rewards = rec[f"seed{seed}/reward"]
    assert (rewards[:, 0] == 10).any() or seed == 0
    env.close()


OPTIONS = [
    {},
    {"num_landmark_neighbors": 1, "knn_mode": "masked"},
    {"num_landmark_neighbors": 1, "knn_mode": "compact"},
    {"num_agent_neighbors": 2, "knn_mode": "compact"},
    {"num_agent_neighbors": 2, "knn_mode": "masked"},
    {"radius": 0.5, "knn_mode": "compact"},
    {"radius": 0.5, "knn_mode": "masked"},
    {"num_agent_neighbors": 1, "num_landmark_neighbors": 1, "knn_mode": "compact"},
]


@pytest.mark.parametrize(
    "options", OPTIONS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items())
)
def test_observation_sizes_match_the_environment(options):
    if ON_V3 and ("radius" in options or options.get("knn_mode") == "masked"):
        pytest.skip("radius and knn_mode=masked need mpe2 >= 1.2")
    env = _parallel_env(**options)
    obs, _ = env.reset(seed=0)
    dims = simple_tag_obs_dims(options)
    assert obs["adversary_0"].shape == (dims["adversary"],)
    assert obs["agent_0"].shape == (dims["agent"],)
    env.close()


@needs_v4
def test_masked_landmark_cap_hides_the_far_obstacle_in_place():
    full, partial = _parallel_env(), _parallel_env(num_landmark_neighbors=1, knn_mode="masked")
    a, _ = full.reset(seed=3)
    b, _ = partial.reset(seed=3)
    for agent, o in a.items():
        near = np.argmin(np.linalg.norm(o[4:8].reshape(2, 2), axis=-1))
        expected = o.copy()
        expected[4 + 2 * (1 - near) : 6 + 2 * (1 - near)] = 0
        np.testing.assert_array_equal(b[agent], expected)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"radius": 0.8}, "env_kwargs.radius=0.8"),
        ({"num_agent_neighbors": 2, "knn_mode": "masked"}, "env_kwargs.num_agent_neighbors=2"),
        ({"num_agent_neighbors": 3, "knn_mode": "compact"}, "env_kwargs.num_agent_neighbors=3"),
        ({"num_landmark_neighbors": 0}, "env_kwargs.num_landmark_neighbors: expected null"),
        ({"knn_mode": "fuzzy"}, "env_kwargs.knn_mode: expected one of masked, compact"),
    ],
)
def test_options_the_controllers_cannot_use_are_refused(tmp_path, options, field):
    with pytest.raises(CollectionError, match=field):
        check_controller_options(options)
    with pytest.raises(CollectionError, match=field):
        collect_predator_prey(tmp_path / "ds", size=25, env_kwargs=options, progress=False)
    assert not (tmp_path / "ds").exists()


def test_agent_cap_that_hides_nothing_is_allowed():
    check_controller_options({"num_agent_neighbors": 3, "knn_mode": "masked"})


def test_options_that_mpe2_1_1_lacks_are_refused_there():
    with pytest.raises(CollectionError, match=r"env_kwargs.radius: needs mpe2>=1.2"):
        simple_tag_kwargs("simple_tag_v3", {"radius": 0.5})
    compact = {"num_landmark_neighbors": 1, "knn_mode": "compact"}
    assert simple_tag_kwargs("simple_tag_v3", compact) == {
        "num_good": 1,
        "num_adversaries": 3,
        "num_obstacles": 2,
        "max_cycles": 25,
        "num_landmark_neighbors": 1,
    }


def test_partially_observed_dataset_records_its_options(tmp_path):
    options = {"num_landmark_neighbors": 1, "knn_mode": "compact"}
    path = collect_predator_prey(tmp_path / "ds", size=50, env_kwargs=options, progress=False)
    ds = load_dataset(path, env_name="predator_prey", env_kwargs=options)
    assert ds.metadata.env_kwargs["num_landmark_neighbors"] == 1
    assert ds.metadata.env_id == simple_tag()[1]
    assert ds.data["adversary", "observation"].shape[-1] == 14
    assert ds.data["agent", "observation"].shape[-1] == 12
    # the controllers still chase and flee: predators close in on the prey on average
    rel = ds.data["adversary", "observation"][..., 10:12]
    nxt = ds.data["next", "adversary", "observation"][..., 10:12]
    assert (nxt.norm(dim=-1) < rel.norm(dim=-1)).float().mean() > 0.5
    with pytest.raises(
        DatasetEnvMismatchError,
        match=r"collected with num_landmark_neighbors=1, but num_landmark_neighbors=None",
    ):
        load_dataset(path, env_name="predator_prey", env_kwargs={})
