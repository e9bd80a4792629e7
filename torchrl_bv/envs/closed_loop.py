"""Former name of :mod:`torchrl_bv.envs.episodes` (real-environment episodes), kept as an alias.

Examples:
    >>> from torchrl_bv.envs import closed_loop, episodes
    >>> closed_loop.run_episode is episodes.run_episode
    True
"""

from torchrl_bv.envs.episodes import (
    HeuristicPilot,
    heuristic_pilot,
    lunar_lander_metrics,
    make_lunar_lander,
    predator_prey_metrics,
    random_actions,
    random_predators,
    run_episode,
    scripted_controller,
    scripted_predators,
    timed_out,
)

__all__ = [
    "HeuristicPilot",
    "heuristic_pilot",
    "lunar_lander_metrics",
    "make_lunar_lander",
    "predator_prey_metrics",
    "random_actions",
    "random_predators",
    "run_episode",
    "scripted_controller",
    "scripted_predators",
    "timed_out",
]
