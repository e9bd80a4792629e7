"""Collect the two reference datasets with a torchrl ``Collector`` and write them to disk.

* :func:`collect_lunar_lander`: ``LunarLander-v3`` (``continuous=True``) through torchrl's
  ``GymEnv``, ``num_envs`` copies stepped together in one process (a gymnasium
  ``SyncVectorEnv`` with auto-reset disabled, so torchrl resets each copy itself), flown by
  the human-like :class:`~torchrl_bv.data.operators.LunarLanderPilot` or, with
  ``operator="keyboard"``, by a person (:mod:`torchrl_bv.data.keyboard`).
* :func:`collect_predator_prey`: mpe2's ``simple_tag_v4`` (``simple_tag_v3`` on mpe2 1.1; the
  same world, see :mod:`torchrl_bv.data.mpe`) through ``PettingZooWrapper`` (parallel API,
  categorical actions), driven by :class:`~torchrl_bv.data.operators.PredatorPreyController`.

**Whole episodes.** Collection runs until the completed episodes hold at least ``size``
transitions; the dataset is then the first episodes to complete (see
:mod:`torchrl_bv.data.episodes`) whose total first reaches ``size``. So
``size <= N < size + longest episode``; episodes still running at the end are dropped.
For predator-prey every episode lasts ``max_cycles`` (25) steps, so N is ``size`` rounded up
to a multiple of 25.

Same arguments (seed, size, operator parameters, ``num_envs``) and same package versions
give a byte-identical dataset directory.

Examples:
    >>> import tempfile
    >>> from torchrl_bv.data import collect_predator_prey, load_dataset
    >>> path = collect_predator_prey(f"{tempfile.mkdtemp()}/pp", size=50, progress=False)
    >>> ds = load_dataset(path, env_name="predator_prey")
    >>> ds.data["adversary", "observation"].shape, ds.metadata.num_episodes
    (torch.Size([50, 3, 16]), 2)
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import Compose, EnvBase, GymEnv, InitTracker, SerialEnv, TransformedEnv
from tqdm.auto import tqdm

from torchrl_bv._checks import is_int
from torchrl_bv.data.episodes import complete_transitions, whole_episodes
from torchrl_bv.data.errors import CollectionError
from torchrl_bv.data.keys import KEYS
from torchrl_bv.data.mpe import (
    check_controller_options,
    simple_tag,
    simple_tag_kwargs,
)
from torchrl_bv.data.operators import (
    KeyboardPilotConfig,
    LunarLanderPilot,
    LunarLanderPilotConfig,
    PredatorPreyConfig,
    PredatorPreyController,
)
from torchrl_bv.data.pettingzoo import StackedPettingZooWrapper
from torchrl_bv.data.schema import ENV_SCHEMAS
from torchrl_bv.data.storage import DatasetMetadata, check_writable, save_dataset

__all__ = [
    "DEFAULT_LUNAR_LANDER_SIZE",
    "DEFAULT_PREDATOR_PREY_SIZE",
    "SyncVectorGymEnv",
    "collect_lunar_lander",
    "collect_predator_prey",
    "make_lunar_lander_env",
    "make_predator_prey_env",
]

DEFAULT_LUNAR_LANDER_SIZE = 70_394
DEFAULT_PREDATOR_PREY_SIZE = 30_000
_LUNAR_LANDER = ENV_SCHEMAS["lunar_lander"]
_PREDATOR_PREY = ENV_SCHEMAS["predator_prey"]


class SyncVectorGymEnv(GymEnv):
    """``GymEnv`` whose ``num_envs`` copies run in-process (gymnasium ``SyncVectorEnv``).

    torchrl's ``GymEnv(num_envs=n)`` builds an ``AsyncVectorEnv`` (one process per copy).
    For a cheap simulator such as LunarLander, stepping the copies in one process amortises
    torchrl's per-step TensorDict work over the batch without any inter-process traffic.
    Auto-reset is disabled, so torchrl resets finished copies (partial ``_reset``) and every
    ``("next", "observation")`` is the true last observation.
    """

    def _async_env(self, *args: Any, **kwargs: Any) -> gym.vector.SyncVectorEnv:
        return gym.vector.SyncVectorEnv(
            *args, autoreset_mode=gym.vector.AutoresetMode.DISABLED, **kwargs
        )


def _config(cls: type, value: Any, name: str) -> Any:
    """A config dataclass from ``None``, an instance or a mapping (e.g. a Hydra node)."""
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(value) - names)
        if unknown:
            raise CollectionError(
                None,
                f"{name}: unknown field(s) {unknown} for {cls.__name__}; known {sorted(names)}",
            )
        try:
            return cls(**dict(value))
        except ValueError as err:
            raise CollectionError(None, str(err)) from None
    raise CollectionError(
        None, f"{name}: expected a {cls.__name__} or a mapping, got {type(value).__name__}"
    )


def _check_size(size: int) -> None:
    if not is_int(size) or size < 1:
        raise CollectionError(None, f"size: expected an integer >= 1, got {size!r}")


def make_lunar_lander_env(
    pilot: LunarLanderPilot, *, num_envs: int = 16, seed: int = 0
) -> TransformedEnv:
    """``LunarLander-v3`` (continuous) x ``num_envs``, with the pilot's state primer.

    Examples:
        >>> env = make_lunar_lander_env(LunarLanderPilot(), num_envs=2)
        >>> env.batch_size, env.action_spec.shape
        (torch.Size([2]), torch.Size([2, 2]))
        >>> env.close()
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise CollectionError(None, f"num_envs: expected an integer >= 1, got {num_envs!r}")
    base = SyncVectorGymEnv(_LUNAR_LANDER.env_id, num_envs=num_envs, **_LUNAR_LANDER.default_kwargs)
    env = TransformedEnv(base, Compose(InitTracker(), pilot.make_tensordict_primer()))
    env.set_seed(seed)
    return env


def make_predator_prey_env(*, seed: int = 0, **env_kwargs: Any) -> StackedPettingZooWrapper:
    """mpe2 ``simple_tag`` (parallel API, discrete moves) wrapped by ``PettingZooWrapper``.

    The wrapper is :class:`~torchrl_bv.data.pettingzoo.StackedPettingZooWrapper`, torchrl's
    with a faster step of the same output.

    Args:
        seed: environment seed.
        **env_kwargs: world and observation options (defaults: 1 prey, 3 predators,
            2 obstacles, 25 steps per episode, full observation; see
            :mod:`torchrl_bv.data.mpe`).

    Raises:
        CollectionError: an option out of range or unknown to the installed mpe2.

    Examples:
        >>> env = make_predator_prey_env()
        >>> env.group_map
        {'adversary': ['adversary_0', 'adversary_1', 'adversary_2'], 'agent': ['agent_0']}
        >>> env.close()
    """
    module, env_id = simple_tag()
    kwargs = {**simple_tag_kwargs(env_id, env_kwargs), "continuous_actions": False}
    with warnings.catch_warnings():
        # torchrl warns for any PettingZoo release other than the one its CI pins
        warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
        return StackedPettingZooWrapper(
            module.parallel_env(**kwargs),
            categorical_actions=True,
            use_mask=False,
            return_state=False,
            seed=seed,
        )


def _stored_keys(env_name: str, env_kwargs: Mapping[str, Any]) -> list:
    fields = ENV_SCHEMAS[env_name].fields(env_kwargs)
    return [k for k in fields if k not in (KEYS.episode, KEYS.step)]


@contextlib.contextmanager
def _single_threaded():
    """Run torch ops on one thread, restoring the setting afterwards.

    The tensors of a collection step are tiny; on a busy machine an intra-op thread pool
    made some reductions wait milliseconds for a parked thread (3x slower collection).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


@contextlib.contextmanager
def collector_batches(
    env: EnvBase,
    policy: TensorDictModuleBase,
    *,
    frames_per_batch: int,
    keys: list | None = None,
) -> Iterator[Iterator[TensorDictBase]]:
    """The batches of a torchrl ``Collector`` on ``env``, shut down when the block ends.

    Each batch holds ``keys`` (all when ``None``) with a leading env dimension (``[1, T]``
    for an unbatched env), ready to be concatenated along time.
    """
    collector = Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=-1,
        auto_register_policy_transforms=False,
    )

    def batches() -> Iterator[TensorDictBase]:
        for batch in collector:
            if keys is not None:
                batch = batch.select(*keys)
            yield batch.unsqueeze(0) if env.batch_size == () else batch

    try:
        yield batches()
    finally:
        collector.shutdown()


def _collect_whole_episodes(
    env: EnvBase,
    policy: TensorDictModuleBase,
    *,
    size: int,
    frames_per_batch: int,
    keys: list,
    progress: bool,
    desc: str,
) -> TensorDictBase:
    """Run a torchrl ``Collector`` until complete episodes hold ``size`` transitions."""
    # the env already carries what the policy needs (InitTracker and primer when stateful)
    with (
        _single_threaded(),
        collector_batches(env, policy, frames_per_batch=frames_per_batch, keys=keys) as batches,
    ):
        pieces = []
        bar = tqdm(total=size, desc=desc, unit="transition", unit_scale=True, disable=not progress)
        try:
            for batch in batches:
                pieces.append(batch)
                done = torch.cat([p.get(KEYS.next_done) for p in pieces], 1).squeeze(-1)
                complete = complete_transitions(done)
                bar.update(min(complete, size) - bar.n)
                if complete >= size:
                    break
        finally:
            bar.close()
    rollout = torch.cat(pieces, 1) if len(pieces) > 1 else pieces[0]
    return whole_episodes(rollout, size=size)


def collect_lunar_lander(
    out_dir: str | os.PathLike,
    *,
    size: int = DEFAULT_LUNAR_LANDER_SIZE,
    seed: int = 0,
    operator: Literal["scripted", "keyboard"] = "scripted",
    operator_config: LunarLanderPilotConfig | KeyboardPilotConfig | Mapping | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    num_envs: int = 16,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Collect LunarLander (continuous) transitions and save them as a dataset directory.

    Args:
        out_dir: dataset directory to create (refused if it exists, unless ``overwrite``).
        size: minimum number of transitions; whole episodes are kept (module docstring).
            For ``operator="keyboard"``: stop once this many are recorded (or when the
            window is closed).
        seed: seed of the environments and of the pilot's noise.
        operator: ``"scripted"`` (:class:`LunarLanderPilot`) or ``"keyboard"`` (a person).
        operator_config: :class:`LunarLanderPilotConfig` (scripted) or
            :class:`KeyboardPilotConfig` (keyboard), or a mapping of their fields.
        env_kwargs: must be empty: ``LunarLander-v3`` is always the continuous version
            (accepted so that every environment's collection takes the same keywords).
        num_envs: environments stepped together (scripted operator only); part of what
            determines the data, recorded in the metadata.
        overwrite: replace an existing dataset at ``out_dir``.
        progress: show a tqdm bar (transitions/s).

    Returns:
        The dataset directory.

    Raises:
        DatasetExistsError: ``out_dir`` exists and ``overwrite`` is false (before collecting).
        CollectionError: bad ``size``, ``operator`` or ``operator_config``.

    Examples:
        >>> import tempfile
        >>> from torchrl_bv.data import load_dataset
        >>> path = collect_lunar_lander(f"{tempfile.mkdtemp()}/ll", size=300, num_envs=2,
        ...                             progress=False)
        >>> ds = load_dataset(path, env_name="lunar_lander")
        >>> len(ds) >= 300, ds.data["observation"].shape[-1], ds.metadata.operator
        (True, 8, 'scripted')
    """
    _check_size(size)
    if env_kwargs:
        raise CollectionError(
            None,
            f"env_kwargs: LunarLander takes no environment arguments, got {sorted(env_kwargs)}",
        )
    if operator == "keyboard":
        from torchrl_bv.data.keyboard import collect_lunar_lander_keyboard

        return collect_lunar_lander_keyboard(
            out_dir,
            size=size,
            seed=seed,
            config=_config(KeyboardPilotConfig, operator_config, "operator_config"),
            overwrite=overwrite,
            progress=progress,
        )
    if operator != "scripted":
        raise CollectionError(
            None, f"operator: expected 'scripted' or 'keyboard', got {operator!r}"
        )
    config = _config(LunarLanderPilotConfig, operator_config, "operator_config")
    path = check_writable(out_dir, overwrite=overwrite)
    pilot = LunarLanderPilot(config, seed=seed)
    env = make_lunar_lander_env(pilot, num_envs=num_envs, seed=seed)
    frames_per_batch = num_envs * min(64, -(-size // num_envs))
    data = _collect_whole_episodes(
        env,
        pilot,
        size=size,
        frames_per_batch=frames_per_batch,
        keys=_stored_keys("lunar_lander", {}),
        progress=progress,
        desc="LunarLander",
    )
    metadata = DatasetMetadata(
        env_name="lunar_lander",
        operator="scripted",
        operator_params={"class": "LunarLanderPilot", **config.to_dict()},
        seed=seed,
        requested_size=size,
        collection={
            "collector": "torchrl.collectors.Collector",
            "env": "SyncVectorGymEnv",
            "num_envs": num_envs,
            "frames_per_batch": frames_per_batch,
            "episodes": "whole: first completed episodes reaching requested_size",
        },
    )
    return save_dataset(data, path, metadata=metadata, overwrite=overwrite)


def collect_predator_prey(
    out_dir: str | os.PathLike,
    *,
    size: int = DEFAULT_PREDATOR_PREY_SIZE,
    seed: int = 0,
    operator: Literal["scripted"] = "scripted",
    operator_config: PredatorPreyConfig | Mapping | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    num_envs: int = 1,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Collect MPE ``simple_tag`` steps with the scripted controllers and save them.

    Args:
        out_dir: dataset directory to create (refused if it exists, unless ``overwrite``).
        size: minimum number of environment steps (one step = one transition of every agent);
            whole episodes are kept.
        seed: environment seed (the controllers are deterministic).
        operator: ``"scripted"``, the only one (the keyword every collection takes).
        operator_config: :class:`PredatorPreyConfig` or a mapping of its fields.
        env_kwargs: ``simple_tag`` arguments overriding the defaults (``num_good=1``,
            ``num_adversaries=3``, ``num_obstacles=2``, ``max_cycles=25``) and the
            partial-observability options of :mod:`torchrl_bv.data.mpe` (full observation
            by default; options that hide what the controllers read are refused).
        num_envs: MPE worlds stepped together. ``1`` (the reference) steps one world;
            ``n > 1`` steps ``n`` worlds (a torchrl ``SerialEnv``, seeded from ``seed``) and
            batches the controllers over them: about twice as many steps per second at 8,
            but a different dataset (the worlds' episodes interleaved), deterministic under
            ``(seed, num_envs)`` and recorded in the metadata (and the cache name).
        overwrite: replace an existing dataset at ``out_dir``.
        progress: show a tqdm bar (transitions/s).

    Returns:
        The dataset directory.

    Raises:
        DatasetExistsError: ``out_dir`` exists and ``overwrite`` is false (before collecting).
        CollectionError: bad ``size``, ``operator``, ``operator_config``, ``env_kwargs`` or
            ``num_envs``.
    """
    _check_size(size)
    if operator != "scripted":
        raise CollectionError(
            None, f"operator: predator-prey is driven by the scripted controllers, got {operator!r}"
        )
    if not is_int(num_envs) or num_envs < 1:
        raise CollectionError(None, f"num_envs: expected an integer >= 1, got {num_envs!r}")
    env_kwargs = dict(env_kwargs or {})
    unknown = sorted(set(env_kwargs) - set(_PREDATOR_PREY.default_kwargs))
    if unknown:
        raise CollectionError(
            None,
            f"env_kwargs: unknown argument(s) {unknown}; "
            f"expected some of {sorted(_PREDATOR_PREY.default_kwargs)}",
        )
    full_kwargs = _PREDATOR_PREY.full_kwargs(env_kwargs)
    check_controller_options(full_kwargs)
    config = _config(PredatorPreyConfig, operator_config, "operator_config")
    # the prey controller finds the predators after the obstacle slots
    obstacle_slots = full_kwargs["num_obstacles"]
    if full_kwargs["knn_mode"] == "compact" and full_kwargs["num_landmark_neighbors"] is not None:
        obstacle_slots = full_kwargs["num_landmark_neighbors"]
    if config.num_obstacles != obstacle_slots:
        config = dataclasses.replace(config, num_obstacles=obstacle_slots)
    path = check_writable(out_dir, overwrite=overwrite)
    if num_envs == 1:
        env = make_predator_prey_env(seed=seed, **env_kwargs)
    else:
        env = SerialEnv(
            num_envs, functools.partial(make_predator_prey_env, seed=seed, **env_kwargs)
        )
        env.set_seed(seed)
    env_id = simple_tag()[1]
    controller = PredatorPreyController(config)
    # whole episodes per batch (every episode lasts max_cycles steps), no more than needed
    cycles = full_kwargs["max_cycles"]
    per_env = -(-size // num_envs)
    frames_per_batch = num_envs * cycles * min(max(1, 20 // num_envs), -(-per_env // cycles))
    data = _collect_whole_episodes(
        env,
        controller,
        size=size,
        frames_per_batch=frames_per_batch,
        keys=_stored_keys("predator_prey", full_kwargs),
        progress=progress,
        desc="predator-prey",
    )
    metadata = DatasetMetadata(
        env_name="predator_prey",
        operator="scripted",
        operator_params={"class": "PredatorPreyController", **config.to_dict()},
        seed=seed,
        env_id=env_id,
        env_kwargs=full_kwargs,
        requested_size=size,
        collection={
            "collector": "torchrl.collectors.Collector",
            "env": f"PettingZooWrapper({env_id}.parallel_env)"
            + ("" if num_envs == 1 else f" x {num_envs} (SerialEnv)"),
            "num_envs": num_envs,
            "frames_per_batch": frames_per_batch,
            "episodes": "whole: first completed episodes reaching requested_size",
        },
    )
    return save_dataset(data, path, metadata=metadata, overwrite=overwrite)
