"""The keyboard operator on a dummy video driver with scripted key events."""

import os

import pygame
import pytest
import torch

from torchrl_bv.data import (
    CollectionError,
    KeyboardPilotConfig,
    collect_lunar_lander,
    collect_lunar_lander_keyboard,
    load_dataset,
)


@pytest.fixture(autouse=True)
def headless(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")


def _key(kind, key):
    pygame.event.post(pygame.event.Event(kind, key=key))


def test_actions_match_the_keys(tmp_path):
    def person(step, episodes):
        if step == 0:
            _key(pygame.KEYDOWN, pygame.K_UP)
        elif step == 10:
            _key(pygame.KEYUP, pygame.K_UP)
            _key(pygame.KEYDOWN, pygame.K_LEFT)
        elif step == 15:
            _key(pygame.KEYDOWN, pygame.K_RIGHT)  # both: they cancel
        elif step == 20:
            _key(pygame.KEYUP, pygame.K_LEFT)
        elif step == 25:
            _key(pygame.KEYUP, pygame.K_RIGHT)
        if episodes == 1:
            pygame.event.post(pygame.event.Event(pygame.QUIT))  # closes the window

    path = collect_lunar_lander_keyboard(
        tmp_path / "human",
        seed=0,
        config=KeyboardPilotConfig(fps=0),
        on_step=person,
        progress=False,
    )
    ds = load_dataset(path, env_name="lunar_lander")
    assert ds.metadata.operator == "keyboard" and ds.num_episodes == 1
    actions = ds.data["action"]
    expected = torch.tensor([[-1.0, 0.0]]).repeat(len(actions), 1)
    expected[:10, 0] = 1.0
    expected[10:15, 1] = -1.0
    expected[20:25, 1] = 1.0
    torch.testing.assert_close(actions, expected)
    # the lander fell and crashed: one whole episode, ended by termination
    assert bool(ds.data["next", "done"][-1]) and int(ds.data["step"][-1]) == len(actions) - 1
    torch.testing.assert_close(ds.data["next", "observation"][:-1], ds.data["observation"][1:])


def test_ctrl_c_keeps_finished_episodes(tmp_path):
    seen = {}

    def person(step, episodes):
        if episodes == 2 and "second_done" not in seen:
            seen["second_done"] = step
        if episodes == 2 and step == seen["second_done"] + 5:
            raise KeyboardInterrupt  # mid-way through the third episode

    path = collect_lunar_lander_keyboard(
        tmp_path / "human", config=KeyboardPilotConfig(fps=0), on_step=person, progress=False
    )
    ds = load_dataset(path)
    assert ds.num_episodes == 2 and len(ds) == seen["second_done"]
    assert sorted(os.listdir(tmp_path)) == ["human"]


def test_size_stops_after_the_episode_and_cli_entry_point(tmp_path):
    path = collect_lunar_lander(
        tmp_path / "human", size=1, operator="keyboard", operator_config={"fps": 0}, progress=False
    )
    ds = load_dataset(path)
    assert ds.num_episodes == 1 and ds.metadata.operator_params["fps"] == 0


def test_nothing_finished_nothing_saved(tmp_path):
    def person(step, episodes):
        if step == 3:
            _key(pygame.KEYDOWN, pygame.K_ESCAPE)

    with pytest.raises(CollectionError, match="human: no episode was completed; nothing was saved"):
        collect_lunar_lander_keyboard(
            tmp_path / "human", config=KeyboardPilotConfig(fps=0), on_step=person, progress=False
        )
    assert os.listdir(tmp_path) == []


def test_no_display_is_refused_before_anything_is_recorded(tmp_path, monkeypatch):
    # Without a display SDL silently falls back to its invisible "offscreen" driver; nobody
    # could fly that. Simulated here so that no real window opens on a desktop either.
    monkeypatch.setattr(pygame.display, "get_driver", lambda: "offscreen")
    out = tmp_path / "kb"
    with pytest.raises(CollectionError, match="no display to open the keyboard window"):
        collect_lunar_lander_keyboard(out, size=10, progress=False)
    assert not out.exists()
