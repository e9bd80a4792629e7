"""Online model-based RL: fly the model's planner, grow the dataset, train the model on.

:class:`OnlineLoop` runs, per iteration ``i``:

1. the trainer's model is the one the last iteration ended with (read back from the
   checkpoint when the process resumes);
2. ``episodes`` real episodes of the policy (e.g. an :class:`~torchrl_bv.envs.MPCPolicy`
   planning with that model, with optional exploration noise, :class:`ExplorationNoise`),
   flown through a torchrl :class:`~torchrl.collectors.Collector`
   (:func:`collect_episodes`), seeded with ``seed + 1 + i``; they are scored (the
   environment's ``score`` and ``metrics``) and the planning model's raw NLL along them is
   measured;
3. they are appended to the run's dataset on disk, atomically, together with that summary
   (:func:`~torchrl_bv.data.online.append_episodes`);
4. the dataset is split again by episode (the old episodes keep their split,
   :func:`~torchrl_bv.data.online.online_splits`) and the **same** trainer object trains
   ``epochs`` more epochs with :func:`~torchrl_bv.trainers.fit` (its CSV logs continue
   across iterations, a checkpoint is written every ``checkpoint_every`` epochs and at the
   end of the iteration): a fixed-alpha trainer keeps its optimiser state, the twins keep
   their parameters, t-Adam state and meta-policy;
5. the iteration's record is appended to ``run_dir/mbrl.json`` (rewritten atomically).

The normalisers of the model are **kept** (fitted once, on the starting data, before the
loop): refitting them would change the function the trained weights compute (and the
optimisers' moments, which are relative to that scaling), so every iteration would start
from a perturbed model instead of continuing the last one.

**Resume.** The loop always continues from what is on disk: ``mbrl.json`` says which
iterations are finished, the dataset's online record which iterations' episodes are
appended, and the checkpoint how far training went. A kill at any point loses no appended
episode and duplicates none: killed before an append, the iteration's episodes are flown
again (the same episodes: the same model, seeds and draws); killed after it, they are not
flown again, and training resumes from its last checkpoint as :func:`fit` does. So a
resumed run ends with the same dataset, checkpoint and ``mbrl.json`` as an uninterrupted
one, except for the timing entries (``ONLINE_KEYS.timing``).

Examples:
    >>> import tempfile
    >>> import torch
    >>> from torchrl.envs import GymEnv
    >>> from torchrl_bv.data import DatasetMetadata
    >>> from torchrl_bv.data.online import start_online_dataset
    >>> from torchrl_bv.envs import (LunarLanderReward, LunarLanderTermination, ModelEnv,
    ...                              MPCPolicy, make_planner)
    >>> from torchrl_bv.modules import GaussianWorldModel
    >>> from torchrl_bv.objectives import MeanNLLLoss
    >>> from torchrl_bv.trainers import FixedAlphaTrainer
    >>> from torchrl.envs.utils import RandomPolicy
    >>> run = tempfile.mkdtemp()
    >>> make_env = lambda: GymEnv("LunarLander-v3", continuous=True)
    >>> env = online_env(make_env, max_steps=10)
    >>> _ = env.set_seed(0)
    >>> start = collect_episodes(env, RandomPolicy(env.action_spec), episodes=3,
    ...                          keys=stored_keys("lunar_lander"))
    >>> meta = DatasetMetadata(env_name="lunar_lander", operator="random", seed=0)
    >>> dataset = start_online_dataset(f"{run}/dataset", start, meta)
    >>> model = GaussianWorldModel(8, 2, hidden_sizes=(16,)).fit_normalizer(start)
    >>> trainer = FixedAlphaTrainer(MeanNLLLoss(model), lr=1e-3)
    >>> dream = ModelEnv(model, LunarLanderReward(), LunarLanderTermination(),
    ...                  action_bounds=(-1.0, 1.0))
    >>> mpc = MPCPolicy(make_planner(dream, "cem_warm", horizon=3, population=8, elites=2))
    >>> loop = OnlineLoop(trainer, dataset, make_env, mpc, run_dir=run, episodes=1,
    ...                   epochs=1, max_steps=10, fractions=(0.34, 0.33, 0.33),
    ...                   progress=False)
    >>> records = loop.run(2)
    >>> [(r["iteration"], r["env_steps"], r["epoch"]) for r in records]
    [(0, 10, 1), (1, 20, 2)]
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.data import Categorical, OneHot
from torchrl.envs import Compose, EnvBase, InitTracker, StepCounter, TransformedEnv
from tqdm.auto import tqdm

from torchrl_bv._checks import is_int, is_real
from torchrl_bv.data.collect import collector_batches
from torchrl_bv.data.episodes import whole_episodes
from torchrl_bv.data.keys import KEYS
from torchrl_bv.data.online import append_episodes, online_record, online_splits
from torchrl_bv.data.schema import get_schema
from torchrl_bv.data.splits import DEFAULT_FRACTIONS
from torchrl_bv.data.storage import OfflineDataset, load_dataset, remove_partial_writes
from torchrl_bv.files import atomic_write_text
from torchrl_bv.names import CHECKPOINTS_DIR, LOG_KEYS, LOGS_DIR, MBRL_FILE, ONLINE_KEYS
from torchrl_bv.trainers.checkpoint import CHECKPOINT_NAME, load_checkpoint, run_fingerprint
from torchrl_bv.trainers.errors import CheckpointError
from torchrl_bv.trainers.fit import fit
from torchrl_bv.trainers.protocol import EpochTrainer, check_trainer

__all__ = [
    "ExplorationNoise",
    "OnlineLoop",
    "collect_episodes",
    "online_env",
    "read_records",
    "stored_keys",
    "summarise_records",
]


def stored_keys(env_name: str, env_kwargs: Mapping[str, Any] | None = None) -> list[NestedKey]:
    """The entries of a collector's output that a dataset of ``env_name`` stores.

    Examples:
        >>> keys = stored_keys("lunar_lander")
        >>> ("next", "done") in keys, "episode" in keys
        (True, False)
    """
    fields = get_schema(env_name).fields(dict(env_kwargs or {}))
    return [key for key in fields if key not in (KEYS.episode, KEYS.step)]


def online_env(make_env: Callable[[], EnvBase], max_steps: int | None = None) -> TransformedEnv:
    """``make_env()`` with torchrl's ``InitTracker`` (and a ``StepCounter(max_steps)``).

    ``is_init`` marks the first step of every episode (a warm-started planner forgets its
    plan there, :class:`~torchrl_bv.envs.ResetPlannerOnInit`); ``max_steps`` truncates
    longer episodes (``None``: the environment's own limit).
    """
    transforms = [InitTracker()]
    if max_steps is not None:
        transforms.append(StepCounter(int(max_steps)))
    return TransformedEnv(make_env(), Compose(*transforms))


def collect_episodes(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    *,
    episodes: int,
    keys: Sequence[NestedKey] | None = None,
    frames_per_batch: int = 1,
) -> TensorDictBase:
    """The first ``episodes`` whole episodes of ``policy`` in ``env``, through a Collector.

    A torchrl :class:`~torchrl.collectors.Collector` steps ``env`` (which resets itself
    after every episode) until ``episodes`` episodes have ended; the result is ``[N]`` in
    the dataset layout (``keys``, plus ``"episode"`` 0, 1, ... and ``"step"``), the
    episodes in the order they ended. With ``frames_per_batch=1`` (default) no step is
    flown after the last episode's end. Seed ``env`` (``env.set_seed``) and torch before
    calling it for a reproducible result.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> from torchrl.envs.utils import RandomPolicy
        >>> env = online_env(lambda: GymEnv("LunarLander-v3", continuous=True), max_steps=4)
        >>> data = collect_episodes(env, RandomPolicy(env.action_spec), episodes=2,
        ...                         keys=stored_keys("lunar_lander"))
        >>> data["episode"].tolist(), data["step"].tolist()
        ([0, 0, 0, 0, 1, 1, 1, 1], [0, 1, 2, 3, 0, 1, 2, 3])
    """
    if not is_int(episodes) or episodes < 1:
        raise ValueError(f"episodes: expected an integer >= 1, got {episodes!r}")
    pieces, ended = [], 0
    with collector_batches(env, policy, frames_per_batch=frames_per_batch, keys=keys) as batches:
        for batch in batches:
            pieces.append(batch)
            ended += int(batch.get(KEYS.next_done).sum())
            if ended >= episodes:
                break
    rollout = torch.cat(pieces, 1) if len(pieces) > 1 else pieces[0]
    data = whole_episodes(rollout)
    return data[data.get(KEYS.episode) < episodes]


class ExplorationNoise(TensorDictModuleBase):
    """Seeded exploration on top of a policy's action (the last module of a policy).

    A continuous action gets Gaussian noise of std ``scale`` and is clipped to its spec
    (``spec.project``); a discrete one (a :class:`~torchrl.data.Categorical` index per
    agent) is replaced, for each agent independently with probability ``scale``, by a
    uniformly random move (epsilon-random). The draws come from ``generator`` only, so the
    policy's own draws (a planner's) are unchanged by the noise.

    Args:
        spec: the action's spec in the real environment (``env.full_action_spec[key]``).
        scale (float): the std (continuous) or the probability (discrete); ``0``: off.

    Keyword Args:
        action_key (NestedKey): the action entry. Defaults to ``"action"``.
        generator (torch.Generator, optional): the noise's generator (seed it).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Categorical
        >>> noise = ExplorationNoise(Bounded(-1.0, 1.0, (2,)), 10.0,
        ...                          generator=torch.Generator().manual_seed(0))
        >>> noise(TensorDict(action=torch.zeros(2)))["action"].abs().tolist()  # clipped
        [1.0, 1.0]
        >>> moves = ExplorationNoise(Categorical(5, (3,)), 1.0, action_key=("g", "action"),
        ...                          generator=torch.Generator().manual_seed(0))
        >>> moves(TensorDict({("g", "action"): torch.zeros(3, dtype=torch.int64)}))[
        ...     "g", "action"].tolist()
        [0, 3, 4]
    """

    def __init__(
        self,
        spec: Any,
        scale: float,
        *,
        action_key: NestedKey = KEYS.action,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if not is_real(scale) or not scale >= 0:
            raise ValueError(f"scale: expected a number >= 0, got {scale!r}")
        self.discrete = isinstance(spec, (Categorical, OneHot)) or not spec.dtype.is_floating_point
        if self.discrete and scale > 1:
            raise ValueError(f"scale: a probability for discrete actions, in [0, 1], got {scale}")
        self.spec = spec
        self.scale = float(scale)
        self.action_key = action_key
        self.generator = generator if generator is not None else torch.Generator()
        self.in_keys = [action_key]
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Perturbs ``tensordict[action_key]`` in place (nothing when ``scale`` is 0)."""
        if self.scale == 0:
            return tensordict
        action = tensordict.get(self.action_key)
        gen = self.generator
        if self.discrete:
            flip = torch.rand(action.shape, generator=gen) < self.scale
            moves = int(self.spec.space.n)
            random = torch.randint(moves, action.shape, generator=gen, dtype=action.dtype)
            action = torch.where(flip.to(action.device), random.to(action.device), action)
        else:
            noise = torch.randn(action.shape, generator=gen, dtype=action.dtype)
            action = self.spec.project(action + self.scale * noise.to(action.device))
        tensordict.set(self.action_key, action)
        return tensordict


def summarise_records(records: Sequence[Mapping[str, Any]], metrics: Sequence[Any] = ()) -> dict:
    """Means over episode records: ``<key>_rate`` of flags, ``<key>_mean`` of numbers.

    With ``metrics`` (objects with ``key``, ``rate`` and ``summary_key``, e.g. the
    environment registry's :class:`~torchrl_bv.environments.Metric`) exactly those are
    summarised, under their ``summary_key``; without, every key of the records. ``None``
    values are left out of a mean (``None`` when none is left).

    Examples:
        >>> summarise_records([{"success": True, "return": 1.0}, {"success": False,
        ...                    "return": None}])
        {'success_rate': 0.5, 'return_mean': 1.0}
    """
    if metrics:
        wanted = [(m.key, bool(m.rate), m.summary_key) for m in metrics]
    else:
        keys = list(records[0]) if records else []
        wanted = [
            (k, all(isinstance(r.get(k), bool) for r in records), "")
            for k in keys
            if k not in ("episode", "seed")
        ]
    out: dict[str, Any] = {}
    for key, rate, name in wanted:
        values = [r.get(key) for r in records]
        if rate:
            out[name or f"{key}_rate"] = sum(bool(v) for v in values) / len(values)
        else:
            numbers = [float(v) for v in values if isinstance(v, (int, float))]
            out[name or f"{key}_mean"] = sum(numbers) / len(numbers) if numbers else None
    return out


def _finite(value: Any) -> Any:
    """JSON-safe: non-finite floats become ``None`` (recursively)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def read_records(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The records of an ``mbrl.json`` (``[]`` when absent).

    Raises:
        CheckpointError: the file is not a JSON list of records.
    """
    path = Path(path)
    if not path.is_file():
        return []
    try:
        records = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path}: not valid JSON ({err}); restore or delete it") from None
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise CheckpointError(f"{path}: expected a JSON list of iteration records")
    return records


class OnlineLoop:
    """Online model-based RL around an :class:`~torchrl_bv.trainers.EpochTrainer`.

    The module docstring gives one iteration's steps and how a run resumes.

    Args:
        trainer: the trainer of the world model (a ``FixedAlphaTrainer`` or a
            ``TwinMetaOptimizer``); it is trained on in place, iteration after iteration.
        dataset: the run's dataset (an :class:`~torchrl_bv.data.OfflineDataset` or its
            directory), grown in place; a plain dataset is all starting data, one made by
            :func:`~torchrl_bv.data.online.start_online_dataset` records its source.
        make_env: ``() -> EnvBase``, a new real environment (one per collection; closed
            after it).
        policy: the real environment's policy, planning with ``trainer.world_model`` (it
            must hold a reference to the model, which training updates in place).

    Keyword Args:
        run_dir: where ``mbrl.json``, ``logs/`` (the CSV logs of every epoch) and
            ``checkpoints/`` go.
        episodes: real episodes per iteration (``>= 1``).
        epochs: training epochs per iteration (``>= 1``).
        initial_epochs: epochs on the starting data before the first iteration (``>= 0``).
        fractions: train / validation / test shares (whole episodes; appended episodes
            are drawn with these probabilities).
        split_seed: seed of the split of the starting data and of the appended episodes'
            draws.
        seed: iteration ``i`` seeds the environment, torch and the noise with
            ``seed + 1 + i``.
        noise: :class:`ExplorationNoise` scale (std, or epsilon for discrete actions).
        action_key: the action the noise perturbs (the planned group's in a multi-agent
            environment).
        max_steps: steps per episode at most (``None``: the environment's limit).
        mpc: the :class:`~torchrl_bv.envs.MPCPolicy` inside ``policy`` (planning time;
            a planner with ``reset`` forgets its warm plan at every episode start).
        score: ``(episode) -> dict``, the record of one episode (e.g. the environment
            registry's ``score``); ``None``: only ``return`` and ``steps``.
        metrics: what ``mbrl.json`` summarises of those records
            (:func:`summarise_records`).
        horizons: open-loop NLL horizons measured along the flown episodes.
        config: the run's configuration, part of the checkpoints' fingerprint.
        checkpoint_every: epochs between checkpoints (and at the end of every iteration).
        extra_loggers: more torchrl loggers that receive every epoch's scalars.
        frames_per_batch: the collector's batch (1: nothing is flown after the last
            episode of an iteration).
        progress: a tqdm bar over the iterations.
    """

    def __init__(
        self,
        trainer: EpochTrainer,
        dataset: OfflineDataset | str | os.PathLike,
        make_env: Callable[[], EnvBase],
        policy: Callable[[TensorDictBase], TensorDictBase],
        *,
        run_dir: str | os.PathLike,
        episodes: int,
        epochs: int,
        initial_epochs: int = 0,
        fractions: Sequence[float] = DEFAULT_FRACTIONS,
        split_seed: int = 0,
        seed: int = 0,
        noise: float = 0.0,
        action_key: NestedKey = KEYS.action,
        max_steps: int | None = None,
        mpc: Any = None,
        score: Callable[[TensorDictBase], dict[str, Any]] | None = None,
        metrics: Sequence[Any] = (),
        horizons: Sequence[int] = (1, 10),
        config: Mapping[str, Any] | None = None,
        checkpoint_every: int = 1,
        extra_loggers: Sequence[Any] = (),
        frames_per_batch: int = 1,
        progress: bool = True,
    ) -> None:
        self.trainer = check_trainer(trainer)
        for name, value, low in (
            ("episodes", episodes, 1),
            ("epochs", epochs, 1),
            ("initial_epochs", initial_epochs, 0),
            ("checkpoint_every", checkpoint_every, 1),
            ("frames_per_batch", frames_per_batch, 1),
        ):
            if not is_int(value) or value < low:
                raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
        if max_steps is not None and (not isinstance(max_steps, int) or max_steps < 1):
            raise ValueError(f"max_steps: expected an integer >= 1 or None, got {max_steps!r}")
        self.path = Path(dataset.path if isinstance(dataset, OfflineDataset) else dataset)
        self.make_env = make_env
        self.policy = policy
        self.run_dir = Path(run_dir)
        self.episodes, self.epochs, self.initial_epochs = episodes, epochs, initial_epochs
        self.fractions = tuple(float(f) for f in fractions)
        self.split_seed, self.seed = int(split_seed), int(seed)
        self.noise, self.action_key, self.max_steps = float(noise), action_key, max_steps
        self.mpc, self.score, self.metrics = mpc, score, tuple(metrics)
        self.horizons = tuple(int(h) for h in horizons)
        self.config = dict(config or {})
        self.checkpoint_every = checkpoint_every
        self.extra_loggers = list(extra_loggers)
        self.frames_per_batch = frames_per_batch
        self.progress = progress

    # ------------------------------------------------------------------ paths
    @property
    def records_path(self) -> Path:
        """``run_dir/mbrl.json``."""
        return self.run_dir / MBRL_FILE

    @property
    def checkpoint_path(self) -> Path:
        """``run_dir/checkpoints/last.pt``."""
        return self.run_dir / CHECKPOINTS_DIR / CHECKPOINT_NAME

    def epochs_after(self, iterations: int) -> int:
        """The epochs trained once ``iterations`` iterations are finished."""
        return self.initial_epochs + iterations * self.epochs

    # ------------------------------------------------------------------ pieces
    def load_dataset(self) -> OfflineDataset:
        """The run's dataset, after putting back what a killed rewrite left."""
        remove_partial_writes(self.path)
        return load_dataset(self.path)

    def _load_trained(self, iteration: int) -> None:
        """The trainer's state as the last training before ``iteration`` left it."""
        expected = self.epochs_after(iteration)
        if not self.checkpoint_path.is_file():
            if expected > 0:
                raise CheckpointError(
                    f"{self.checkpoint_path}: missing, but {expected} epochs were trained "
                    f"before iteration {iteration}; restore it or start the run afresh"
                )
            return
        fingerprint = run_fingerprint(self.trainer, self.config)
        state = load_checkpoint(
            self.checkpoint_path, fingerprint=fingerprint, required=("epoch", "trainer")
        )
        if int(state["epoch"]) != expected:
            raise CheckpointError(
                f"{self.checkpoint_path}: holds epoch {int(state['epoch'])}, but iteration "
                f"{iteration} starts after epoch {expected}; it belongs to another run"
            )
        self.trainer.load_state_dict(state["trainer"])

    def _collection_policy(self, env: EnvBase, generator: torch.Generator) -> TensorDictSequential:
        modules: list[Any] = []
        planner = getattr(self.mpc, "planner", None)
        if callable(getattr(planner, "reset", None)):
            from torchrl_bv.envs.warm_cem import ResetPlannerOnInit  # envs, on use

            modules.append(ResetPlannerOnInit(planner))
        modules.append(self.policy)
        if self.noise > 0:
            spec = env.full_action_spec[self.action_key]
            modules.append(
                ExplorationNoise(spec, self.noise, action_key=self.action_key, generator=generator)
            )
        return TensorDictSequential(*modules)

    def _model_nll(self, episodes: TensorDictBase) -> dict[str, float | None]:
        """The model's raw NLL along ``episodes``: one step, and ``horizons`` steps ahead."""
        from torchrl_bv.data.windows import window_starts
        from torchrl_bv.meta.objectives import OpenLoopNLL, nll_statistics

        model = self.trainer.world_model
        device = next(model.parameters()).device
        data = episodes if device.type == "cpu" else episodes.to(device)
        was_training = model.training
        model.eval()
        try:
            with torch.no_grad():
                mean, _ = nll_statistics(model, data)
                out: dict[str, float | None] = {ONLINE_KEYS.model_nll_mean: float(mean.mean())}
                for h in self.horizons:
                    available = int(window_starts(data, horizon=h).numel())
                    out[ONLINE_KEYS.open_loop(h)] = (
                        float(OpenLoopNLL(h, shift="none", num_sequences=available)(model, data))
                        if available
                        else None
                    )
        finally:
            model.train(was_training)
        return out

    def _episode_record(self, episode: TensorDictBase) -> dict[str, Any]:
        if self.score is not None:
            return dict(self.score(episode))
        reward = episode.get(KEYS.next_reward)
        return {"return": float(reward.double().sum()), "steps": int(episode.shape[0])}

    def collect(self, iteration: int) -> tuple[TensorDictBase, dict[str, Any]]:
        """The episodes of ``iteration`` and their summary (scores, model NLL, timing)."""
        seed = self.seed + 1 + iteration
        dataset_meta = load_dataset(self.path, verify_checksum=False).metadata
        keys = stored_keys(dataset_meta.env_name, dataset_meta.env_kwargs)
        env = online_env(self.make_env, self.max_steps)
        generator = torch.Generator().manual_seed(seed)
        policy = self._collection_policy(env, generator)
        if self.mpc is not None:
            self.mpc.reset_timing()
        begin = time.perf_counter()
        try:
            env.set_seed(seed)
            torch.manual_seed(seed)
            episodes = collect_episodes(
                env,
                policy,
                episodes=self.episodes,
                keys=keys,
                frames_per_batch=self.frames_per_batch,
            )
        finally:
            env.close()
        wall = time.perf_counter() - begin
        ids = episodes.get(KEYS.episode)
        records = [self._episode_record(episodes[ids == j]) for j in range(self.episodes)]
        summary: dict[str, Any] = summarise_records(records, self.metrics)
        summary.update(self._model_nll(episodes))
        steps = int(episodes.shape[0])
        cpu = getattr(self.mpc, "planning_cpu_seconds", None)
        summary[ONLINE_KEYS.planning_cpu_seconds_per_step] = None if cpu is None else cpu / steps
        summary[ONLINE_KEYS.wall_seconds] = wall
        info = {"iteration": iteration, "seed": seed, "noise": self.noise, "summary": summary}
        return episodes, _finite(info)

    def train(self, dataset: OfflineDataset, epochs: int) -> list[dict[str, float]]:
        """Trains until ``epochs`` epochs in all, on the dataset's current split."""
        record = online_record(dataset.metadata)
        splits = online_splits(dataset.data, record, fractions=self.fractions, seed=self.split_seed)
        device = next(self.trainer.world_model.parameters()).device
        if device.type != "cpu":
            splits = type(splits)(*(part.to(device) for part in splits))
        torch.manual_seed(self.seed + epochs)  # fit restores a checkpoint's RNG over this
        return fit(
            self.trainer,
            splits.train,
            splits.validation,
            epochs=epochs,
            log_dir=self.run_dir / LOGS_DIR,
            exp_name="train",
            checkpoint_dir=self.run_dir / CHECKPOINTS_DIR,
            checkpoint_every=self.checkpoint_every,
            resume=True,
            config=self.config,
            progress=False,
            extra_loggers=self.extra_loggers,
        )

    def _record(
        self, iteration: int, dataset: OfflineDataset, history: list[dict[str, float]]
    ) -> dict[str, Any]:
        done = online_record(dataset.metadata)["iterations"][: iteration + 1]
        info = done[iteration]
        last = history[-1] if history else {}
        names = list(self.trainer.hyperparameter_names)
        record = {
            ONLINE_KEYS.iteration: iteration,
            ONLINE_KEYS.env_steps: sum(int(d["transitions"]) for d in done),
            ONLINE_KEYS.episodes: sum(int(d["episodes"]) for d in done),
            ONLINE_KEYS.transitions: sum(int(d["transitions"]) for d in done)
            + int(online_record(dataset.metadata)["initial_transitions"]),
            ONLINE_KEYS.epoch: self.epochs_after(iteration + 1),
            **info["summary"],
            ONLINE_KEYS.alpha_mean: last.get(LOG_KEYS.mean("alpha")),
            ONLINE_KEYS.hyperparameters: {n: last.get(LOG_KEYS.mean(n)) for n in names},
            ONLINE_KEYS.val_nll_mean: last.get(LOG_KEYS.val_nll_mean),
        }
        return _finite(record)

    # ------------------------------------------------------------------ run
    def run(self, iterations: int) -> list[dict[str, Any]]:
        """Runs (or continues) the loop until ``iterations`` iterations; returns the records.

        Raises:
            CheckpointError: ``mbrl.json``, the dataset and the checkpoint disagree (e.g.
                one of them was deleted or belongs to another run).
        """
        if not is_int(iterations) or iterations < 1:
            raise ValueError(f"iterations: expected an integer >= 1, got {iterations!r}")
        records = read_records(self.records_path)
        dataset = self.load_dataset()
        appended = len(online_record(dataset.metadata)["iterations"])
        if not len(records) <= appended <= len(records) + 1:
            raise CheckpointError(
                f"{self.records_path}: records {len(records)} iterations, but the dataset "
                f"{self.path} holds the episodes of {appended}; they belong to different runs"
            )
        if self.initial_epochs and appended == 0:
            self.train(dataset, self.initial_epochs)
        bar = tqdm(
            range(len(records), iterations),
            initial=len(records),
            total=iterations,
            desc="iteration",
            disable=not self.progress,
        )
        for i in bar:
            if appended <= i:
                self._load_trained(i)
                episodes, info = self.collect(i)
                dataset = append_episodes(dataset, episodes, info)
                appended += 1
            history = self.train(dataset, self.epochs_after(i + 1))
            records.append(self._record(i, dataset, history))
            atomic_write_text(self.records_path, json.dumps(records, indent=2) + "\n")
            shown = [m.summary_key for m in self.metrics[:1]] + ["return_mean"]
            bar.set_postfix(
                {k: f"{records[-1][k]:.3g}" for k in shown if records[-1].get(k) is not None},
                refresh=False,
            )
        bar.close()
        return records
