"""The dataset of a run: found in the cache (or at ``dataset.path``), else collected first."""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchrl_bv.experiment.errors import ConfigError
from torchrl_bv.files import exclusive_lock

__all__ = [
    "collect_dataset",
    "collected_line",
    "dataset_lock",
    "dataset_path",
    "prepare_dataset",
]

log = logging.getLogger(__name__)


def dataset_path(cfg: DictConfig) -> Path:
    """``dataset.path``, or the cache entry named after every collection setting.

    The cache name holds the environment, the size, the seed and a hash of the operator's
    parameters and of the environment arguments set in ``dataset.env_kwargs``, so changing
    any of them collects a new dataset instead of reusing a different one.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"env": "lunar_lander", "dataset": {
        ...     "path": None, "cache_dir": "/cache", "size": 500, "seed": 1, "num_envs": 16,
        ...     "operator": {}}})
        >>> str(dataset_path(cfg))
        '/cache/lunar_lander-n500-s1-82a2f9bb'
    """
    ds = cfg.dataset
    if ds.path is not None:
        return Path(os.path.expanduser(str(ds.path)))
    operator = OmegaConf.to_container(ds.operator, resolve=True) if ds.operator else {}
    settings = {"operator": operator, "num_envs": ds.get("num_envs", 16)}
    env_kwargs = env_arguments(cfg)
    if env_kwargs:  # only when set, so the reference datasets keep their cache names
        settings["env_kwargs"] = env_kwargs
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:8]
    root = Path(os.path.expanduser(str(ds.cache_dir)))
    return root / f"{cfg.env}-n{ds.size}-s{ds.seed}-{digest}"


def env_arguments(cfg: DictConfig) -> dict[str, Any]:
    """``dataset.env_kwargs`` without the entries left at the environment's defaults.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> env_arguments(OmegaConf.create({"env": "predator_prey", "dataset": {
        ...     "env_kwargs": {"num_landmark_neighbors": 1, "radius": None}}}))
        {'num_landmark_neighbors': 1}
    """
    from torchrl_bv.data.schema import get_schema

    node = cfg.dataset.get("env_kwargs")
    given = OmegaConf.to_container(node, resolve=True) if node else {}
    defaults = get_schema(cfg.env).default_kwargs
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        known = ", ".join(sorted(defaults)) or "none"
        raise ConfigError(
            f"dataset.env_kwargs: unknown argument(s) {unknown} for {cfg.env}; known: {known}."
        )
    return {k: v for k, v in given.items() if v != defaults[k]}


@contextlib.contextmanager
def dataset_lock(path: Path, *, wait: bool) -> Iterator[None]:
    """Holds the lock of the dataset ``path`` (``.NAME.lock`` beside it) to write it.

    ``collect`` takes it without waiting (a second collection of the same dataset is refused
    with one line naming the first); ``train`` collecting into the cache waits for it, so
    the parallel runs of a sweep collect a missing dataset once. Leftovers of a killed
    writer are removed once the lock is held. Reading a finished dataset needs no lock
    (it appears by an atomic rename), so a read-only dataset can be used.

    Raises:
        LockHeldError: another process writes this dataset and ``wait`` is false.
    """
    from torchrl_bv.data.storage import remove_partial_writes

    def waiting(holder: str) -> None:
        log.info("dataset %s is being written by %s: waiting for it", path, holder)

    path.parent.mkdir(parents=True, exist_ok=True)
    lock_file = path.parent / f".{path.name}.lock"
    with exclusive_lock(lock_file, what=f"dataset {path}", wait=wait, on_wait=waiting):
        for leftover in remove_partial_writes(path):
            log.info("removed %s, left by an interrupted write", leftover)
        yield


def collect_dataset(
    env: str,
    path: Path,
    *,
    size: int,
    seed: int,
    operator: str = "scripted",
    operator_params: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    num_envs: int = 16,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Collects ``size`` transitions of ``env`` into ``path`` with its registered collector.

    ``operator`` is one of the environment's operators (:mod:`torchrl_bv.environments`:
    ``"scripted"``, parametrised by ``operator_params``, or ``"keyboard"`` for LunarLander
    flown by a person); ``env_kwargs`` are the environment arguments. Returns the dataset
    directory; see :func:`prepare_dataset` for an example.
    """
    from torchrl_bv.environments import get_environment

    return get_environment(env).collect(
        path,
        size=size,
        seed=seed,
        operator=operator,
        operator_config=dict(operator_params or {}),
        env_kwargs=env_kwargs,
        num_envs=num_envs,
        overwrite=overwrite,
        progress=progress,
    )


def collected_line(path: Path, asked: int) -> str:
    """What a collection gave: ``collected 3,210 transitions (14 whole episodes; size=3000 asked)``.

    Collectors stop at the end of the episode that reaches ``size``, so a dataset holds at
    least ``size`` transitions, usually more.

    Examples:
        >>> import tempfile
        >>> from torchrl_bv.data import DatasetMetadata, save_dataset
        >>> from torchrl_bv.data.synthetic import example_transitions
        >>> data = example_transitions(num_episodes=3, episode_length=5)
        >>> meta = DatasetMetadata(env_name="lunar_lander", operator="example", seed=0)
        >>> path = save_dataset(data, f"{tempfile.mkdtemp()}/d", metadata=meta)
        >>> collected_line(path, 12)
        'collected 15 transitions (3 whole episodes; size=12 asked)'
    """
    from torchrl_bv.data.storage import METADATA_FILE, DatasetMetadata

    meta = DatasetMetadata.from_json((path / METADATA_FILE).read_text(), path=path)
    return (
        f"collected {meta.size:,} transitions ({meta.num_episodes:,} whole episodes; "
        f"size={asked} asked)"
    )


def prepare_dataset(cfg: DictConfig, *, progress: bool = True) -> Any:
    """Loads the run's dataset, collecting it first when absent; checks its environment.

    Only a collection takes the dataset's lock (:func:`dataset_lock`, waiting for another
    process collecting it); an existing dataset is read without writing anything.

    Examples:
        >>> import tempfile
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"env": "predator_prey", "dataset": {
        ...     "path": None, "cache_dir": tempfile.mkdtemp(), "size": 30, "seed": 0,
        ...     "num_envs": 1, "operator": {"edge_fraction": 0.9}}})
        >>> ds = prepare_dataset(cfg, progress=False)  # collected into the cache
        >>> ds.path == dataset_path(cfg), len(ds) >= 30
        (True, True)
        >>> prepare_dataset(cfg, progress=False).metadata.checksum == ds.metadata.checksum
        True
    """
    from torchrl_bv.data import load_dataset

    path = dataset_path(cfg)
    env_kwargs = env_arguments(cfg)
    if cfg.dataset.path is not None and not path.exists():
        # A path the user typed is never collected into: a typo would start a long
        # collection in the wrong place. The cache (dataset.path=null) is.
        raise ConfigError(
            f"dataset.path={cfg.dataset.path}: no such dataset; collect it with "
            f"`torchrl-bv collect {cfg.env} out={cfg.dataset.path}`, or leave dataset.path "
            "unset to collect into the cache."
        )
    if not path.exists():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(
                f"dataset.cache_dir={cfg.dataset.cache_dir}: cannot create {path.parent} "
                f"({err.strerror})."
            ) from None
        with dataset_lock(path, wait=True):
            if path.exists():  # collected by the process we waited for
                return load_dataset(path, env_name=cfg.env)
            log.info(
                "dataset %s absent: collecting at least %d transitions of %s (whole episodes)",
                path,
                cfg.dataset.size,
                cfg.env,
            )
            operator = OmegaConf.to_container(cfg.dataset.operator, resolve=True) or {}
            collect_dataset(
                cfg.env,
                path,
                size=int(cfg.dataset.size),
                seed=int(cfg.dataset.seed),
                operator_params=operator,
                env_kwargs=env_kwargs,
                num_envs=int(cfg.dataset.num_envs),
                progress=progress,
            )
            log.info("%s: %s", path, collected_line(path, int(cfg.dataset.size)))
    return load_dataset(path, env_name=cfg.env, env_kwargs=env_kwargs)
