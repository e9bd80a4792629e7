"""Record LunarLander flown by a person: one pygame window, arrow keys, episode by episode.

Every completed episode is saved at once (the dataset directory is rewritten atomically
with all episodes so far), so Ctrl-C, ESC or closing the window at any moment keeps every
finished episode; the episode in progress is dropped. The format is that of the scripted
datasets (``operator`` = ``"keyboard"`` in the metadata).

Examples:
    >>> import os, tempfile, pygame
    >>> os.environ["SDL_VIDEODRIVER"] = "dummy"
    >>> def script(step, episodes):  # a "person" who gives up after the first episode
    ...     if episodes == 1:
    ...         pygame.event.post(pygame.event.Event(pygame.QUIT))
    >>> path = collect_lunar_lander_keyboard(f"{tempfile.mkdtemp()}/human", seed=1,
    ...     config=KeyboardPilotConfig(fps=0), on_step=script, progress=False)
    >>> from torchrl_bv.data import load_dataset
    >>> ds = load_dataset(path)
    >>> ds.metadata.operator, ds.metadata.num_episodes
    ('keyboard', 1)
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs import GymEnv
from tqdm.auto import tqdm

from torchrl_bv.data.errors import CollectionError
from torchrl_bv.data.keys import KEYS
from torchrl_bv.data.operators.keyboard import KeyboardPilot, KeyboardPilotConfig, NoDisplayError
from torchrl_bv.data.schema import ENV_SCHEMAS
from torchrl_bv.data.storage import DatasetMetadata, check_writable, save_dataset

__all__ = ["collect_lunar_lander_keyboard"]

_SCHEMA = ENV_SCHEMAS["lunar_lander"]


def _episode(steps: list[TensorDictBase], episode_id: int) -> TensorDictBase:
    td = torch.stack(steps)
    td.set(KEYS.episode, torch.full((len(steps),), episode_id, dtype=torch.int64))
    td.set(KEYS.step, torch.arange(len(steps)))
    return td


def collect_lunar_lander_keyboard(
    out_dir: str | os.PathLike,
    *,
    size: int | None = None,
    seed: int = 0,
    config: KeyboardPilotConfig | None = None,
    overwrite: bool = False,
    progress: bool = True,
    on_step: Callable[[int, int], None] | None = None,
) -> Path:
    """Open a window, let a person fly, save each finished episode.

    Args:
        out_dir: dataset directory (refused if it exists, unless ``overwrite``).
        size: stop after the episode that brings the total to ``size`` transitions
            (``None``: until ESC / window closed / Ctrl-C).
        seed: seed of the environment (initial states and wind-free terrain).
        config: window parameters.
        overwrite: replace an existing dataset at ``out_dir``.
        progress: show a tqdm bar of recorded transitions.
        on_step: called as ``on_step(step, episodes_saved)`` before each step reads the
            keys (tests inject ``pygame`` events here).

    Returns:
        The dataset directory.

    Raises:
        DatasetExistsError: ``out_dir`` exists and ``overwrite`` is false.
        CollectionError: the session ended before a single episode was completed.
    """
    path = check_writable(out_dir, overwrite=overwrite)
    config = config or KeyboardPilotConfig()
    pilot = KeyboardPilot(config)
    env = GymEnv(_SCHEMA.env_id, render_mode="rgb_array", **_SCHEMA.default_kwargs)
    env.set_seed(seed)
    keys = [k for k in _SCHEMA.fields() if k not in (KEYS.episode, KEYS.step)]
    episodes: list[TensorDictBase] = []
    current: list[TensorDictBase] = []
    total, step = 0, 0
    try:
        pilot.open()
    except NoDisplayError as err:
        env.close()
        raise CollectionError(path, str(err)) from None
    bar = tqdm(desc="keyboard", unit="transition", disable=not progress)
    try:
        td = env.reset()
        while not pilot.stop_requested and (size is None or total < size):
            if on_step is not None:
                on_step(step, len(episodes))
            pilot.show(env.render())
            td = pilot(td)
            if pilot.stop_requested:
                break
            transition, td = env.step_and_maybe_reset(td)
            current.append(transition.select(*keys).clone())
            step += 1
            if transition.get(KEYS.next_done).any():
                episodes.append(_episode(current, len(episodes)))
                total += len(current)
                current = []
                _save(episodes, path, seed=seed, config=config, overwrite=True)
                bar.update(len(episodes[-1]))
    except KeyboardInterrupt:
        print(f"\ninterrupted: kept {len(episodes)} finished episode(s)", file=sys.stderr)
    finally:
        bar.close()
        pilot.close()
        env.close()
    if not episodes:
        raise CollectionError(path, "no episode was completed; nothing was saved")
    return path


def _save(
    episodes: list[TensorDictBase],
    path: Path,
    *,
    seed: int,
    config: KeyboardPilotConfig,
    overwrite: bool,
) -> Path:
    metadata = DatasetMetadata(
        env_name=_SCHEMA.name,
        operator="keyboard",
        operator_params={"class": "KeyboardPilot", **config.to_dict()},
        seed=seed,
        collection={"env": "GymEnv", "num_envs": 1, "episodes": "whole, saved as completed"},
    )
    return save_dataset(torch.cat(episodes), path, metadata=metadata, overwrite=overwrite)
