"""The environment registry: one place that every list and dispatch derives from."""

import pytest

from torchrl_bv import cli
from torchrl_bv.data import CollectionError, collect_lunar_lander, collect_predator_prey
from torchrl_bv.data.schema import ENV_SCHEMAS
from torchrl_bv.environments import ENV_NAMES, ENVIRONMENTS, get_environment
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
