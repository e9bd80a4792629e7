"""The environment registry: one place that every list and dispatch derives from."""

import subprocess
import sys

import pytest

from torchrl_bv import cli
from torchrl_bv.data import CollectionError, collect_lunar_lander, collect_predator_prey
from torchrl_bv.data.schema import ENV_SCHEMAS
from torchrl_bv.environments import ENV_NAMES, ENVIRONMENTS, get_environment, resolve
from torchrl_bv.experiment.build import ENVS


def test_every_list_of_environments_is_the_registry():
    assert tuple(ENV_SCHEMAS) == ENV_NAMES == ENVS == cli.ENV_CHOICES
    assert get_environment("lunar_lander").operators[0] == "scripted"
    with pytest.raises(KeyError, match="expected one of lunar_lander, predator_prey"):
        get_environment("mars")


@pytest.mark.parametrize(
    ("name", "function"),
    [("lunar_lander", collect_lunar_lander), ("predator_prey", collect_predator_prey)],
)
def test_collectors_resolve_and_take_the_same_keywords(name, function):
    env = ENVIRONMENTS[name]
    module, attr = env.collector.split(":")
    assert getattr(__import__(module, fromlist=[attr]), attr) is function


def test_keywords_an_environment_has_no_use_for_are_refused(tmp_path):
    with pytest.raises(CollectionError, match="LunarLander takes no environment arguments"):
        get_environment("lunar_lander").collect(tmp_path / "a", size=10, env_kwargs={"x": 1})
    with pytest.raises(CollectionError, match="driven by the scripted controllers"):
        get_environment("predator_prey").collect(tmp_path / "b", size=10, operator="keyboard")
    with pytest.raises(CollectionError, match="num_envs: expected an integer >= 1, got 0"):
        get_environment("predator_prey").collect(tmp_path / "c", size=10, num_envs=0)
    assert not any(tmp_path.iterdir())


def test_the_registry_imports_no_torch():
    code = (
        "import sys, torchrl_bv.environments as e, torchrl_bv.names\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
        "assert not [m for m in sys.modules if m.startswith('torchrl_bv.') and m not in "
        "('torchrl_bv.environments', 'torchrl_bv.names')]\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("name", ENV_NAMES)
def test_every_reference_of_an_entry_resolves_to_what_it_names(name):
    from torchrl_bv.data.schema import EnvSchema

    env = ENVIRONMENTS[name]
    schema = env.get_schema()
    assert isinstance(schema, EnvSchema) and schema.name == name
    assert ENV_SCHEMAS[name] is schema  # the schemas are the registry's, not a second list
    assert env.max_steps >= 1 and env.operators
    for ref in (env.real_env, env.reward, env.scorer, *env.yardsticks.values()):
        assert callable(resolve(ref)), ref
    if env.termination is not None:
        assert callable(resolve(env.termination)())
    assert (env.planned_group is None) == (env.partner is None)
    if env.planned_group is not None:
        assert env.planned_group in schema.groups
    keys = [m.key for m in env.metrics]
    assert len(set(keys)) == len(keys) and "timeout" in keys and "return" in keys
    assert [m.key for m in env.metrics if m.figure]  # something to draw


def test_model_env_and_planning_policy_follow_the_entry():
    from tensordict.nn import TensorDictSequential

    from torchrl_bv.data.operators import PredatorPreyController
    from torchrl_bv.envs import (
        LunarLanderReward,
        LunarLanderTermination,
        MPCPolicy,
        PursuitReward,
        make_planner,
    )
    from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel

    lunar = ENVIRONMENTS["lunar_lander"]
    dream = lunar.model_env(GaussianWorldModel(8, 2, hidden_sizes=(8,)), sample=True)
    assert isinstance(dream.reward_fn, LunarLanderReward)
    assert isinstance(dream.termination_fn, LunarLanderTermination) and dream.sample
    mpc = MPCPolicy(make_planner(dream, horizon=2, population=4, elites=2))
    assert lunar.planning_policy(mpc, {"noise_std": 0.1}) is mpc

    pp = ENVIRONMENTS["predator_prey"]
    model = MultiGroupWorldModel(
        {
            g: GaussianWorldModel(
                d, 5, group=g, n_agents=n, discrete_actions=True, hidden_sizes=(8,)
            )
            for g, n, d in (("adversary", 3, 16), ("agent", 1, 14))
        }
    )
    dream = pp.model_env(model)
    assert dream.model is model.groups["adversary"]
    assert isinstance(dream.reward_fn, PursuitReward) and dream.termination_fn is None
    mpc = MPCPolicy(make_planner(dream, horizon=2, population=4, elites=2))
    policy = pp.planning_policy(mpc, {"edge_fraction": 0.8})
    assert isinstance(policy, TensorDictSequential)
    partner, planner = policy.module
    assert isinstance(partner, PredatorPreyController) and partner.config.edge_fraction == 0.8
    assert planner is mpc
    with pytest.raises(KeyError, match="expected one of heuristic, random"):
        pp.yardstick("pilot", None)
