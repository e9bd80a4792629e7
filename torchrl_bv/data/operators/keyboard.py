"""A person at the keyboard as a LunarLander operator (pygame window, arrow keys).

Keys (continuous LunarLander): **UP** fires the main engine at full throttle (action[0] = 1,
otherwise -1 = off); **LEFT** / **RIGHT** fire the left / right orientation engine, tilting
the lander left / right (action[1] = -1 / +1, both or neither: 0). **ESC** or closing the
window ends the session.

Key state is tracked from ``KEYDOWN``/``KEYUP`` events (not ``pygame.key.get_pressed``), so
events injected with ``pygame.event.post`` drive it exactly like real key presses; this is
what makes the operator testable with ``SDL_VIDEODRIVER=dummy``.

Examples:
    >>> import os, torch, pygame
    >>> os.environ["SDL_VIDEODRIVER"] = "dummy"  # no window needed here
    >>> from tensordict import TensorDict
    >>> pilot = KeyboardPilot(KeyboardPilotConfig(fps=0))
    >>> pilot.open()
    >>> _ = pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_UP))
    >>> pilot(TensorDict({"observation": torch.zeros(8)}, []))["action"].tolist()
    [1.0, 0.0]
    >>> pilot.close()
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_bv.data.keys import KEYS

__all__ = ["KeyboardPilot", "KeyboardPilotConfig"]


_HEADLESS_DRIVERS = ("offscreen", "dummy")


class NoDisplayError(RuntimeError):
    """The keyboard window cannot be shown: there is no display."""


@dataclass
class KeyboardPilotConfig:
    """Parameters of :class:`KeyboardPilot` (mirrored in the LunarLander recipe).

    Attributes:
        fps: frames (environment steps) per second; 50 is LunarLander's real time, 0 runs
            as fast as possible (tests).
        window_scale: size of the window relative to the 600 x 400 frame.
        caption: window title.
    """

    fps: float = 50.0
    window_scale: float = 1.0
    caption: str = "torchrl-bv: fly the lander (arrows; ESC to finish)"

    def __post_init__(self) -> None:
        if not self.fps >= 0:
            raise ValueError(f"KeyboardPilotConfig.fps: expected >= 0, got {self.fps!r}")
        if not self.window_scale > 0:
            raise ValueError(
                f"KeyboardPilotConfig.window_scale: expected > 0, got {self.window_scale!r}"
            )

    def to_dict(self) -> dict:
        """Plain dict of the parameters (for metadata and recipes)."""
        return dataclasses.asdict(self)


class KeyboardPilot(TensorDictModuleBase):
    """Reads the arrow keys from a pygame window and writes the continuous action.

    Call :meth:`open` before the first step and :meth:`close` at the end; :meth:`show`
    draws a frame. :attr:`stop_requested` becomes true on ESC or when the window is closed.

    Args:
        config: window and pacing parameters.
        action_key: key of the 2-D action written.
    """

    def __init__(self, config: KeyboardPilotConfig | None = None, *, action_key=KEYS.action):
        super().__init__()
        self.config = config or KeyboardPilotConfig()
        self.action_key = action_key
        self.in_keys = []
        self.out_keys = [action_key]
        self.stop_requested = False
        self._pressed = {"up": False, "left": False, "right": False}
        self._screen = None
        self._clock = None

    def open(self) -> None:
        """Initialise pygame and open the window."""
        import pygame

        self._make_window()
        self._clock = pygame.time.Clock()
        self.stop_requested = False

    def _make_window(self) -> None:
        import pygame

        pygame.display.init()
        driver = pygame.display.get_driver()
        if driver in _HEADLESS_DRIVERS and os.environ.get("SDL_VIDEODRIVER") != driver:
            # SDL falls back to an invisible window when there is no display: a session
            # nobody can see would record a crash per episode as if a person had flown it.
            pygame.display.quit()
            raise NoDisplayError(
                f"no display to open the keyboard window on (SDL chose the {driver!r} video "
                "driver); run it on a desktop, or set SDL_VIDEODRIVER=dummy to drive it with "
                "injected events"
            )
        size = (round(600 * self.config.window_scale), round(400 * self.config.window_scale))
        self._screen = pygame.display.set_mode(size)
        pygame.display.set_caption(self.config.caption)

    def close(self) -> None:
        """Close the window."""
        import pygame

        pygame.display.quit()
        self._screen = None

    def show(self, frame: np.ndarray | None) -> None:
        """Draw an ``[H, W, 3]`` RGB frame and wait for the next tick (``fps``)."""
        import pygame

        if self._screen is None:
            raise RuntimeError("KeyboardPilot.show: call open() first")
        if pygame.display.get_surface() is None:
            # closing an mpe2 environment calls pygame.quit(), wherever it happens
            self._make_window()
        if frame is not None:
            surface = pygame.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1)))
            if surface.get_size() != self._screen.get_size():
                surface = pygame.transform.smoothscale(surface, self._screen.get_size())
            self._screen.blit(surface, (0, 0))
        pygame.display.flip()
        if self.config.fps > 0:
            self._clock.tick(self.config.fps)

    def _poll(self) -> None:
        import pygame

        keys = {pygame.K_UP: "up", pygame.K_LEFT: "left", pygame.K_RIGHT: "right"}
        for event in pygame.event.get():
            if event.type == pygame.QUIT:
                self.stop_requested = True
            elif event.type in (pygame.KEYDOWN, pygame.KEYUP):
                if event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE:
                    self.stop_requested = True
                elif event.key in keys:
                    self._pressed[keys[event.key]] = event.type == pygame.KEYDOWN

    def current_action(self) -> torch.Tensor:
        """The action the keys held now command, shape ``[2]``."""
        p = self._pressed
        main = 1.0 if p["up"] else -1.0
        lateral = float(p["right"]) - float(p["left"])
        return torch.tensor([main, lateral])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Read pending key events and write the action they command (in place)."""
        self._poll()
        action = self.current_action().expand(*tensordict.batch_size, 2).clone()
        tensordict.set(self.action_key, action)
        return tensordict
