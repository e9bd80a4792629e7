"""Former name of :mod:`torchrl_bv.experiment.evaluate` (the ``evaluate`` command), an alias.

Examples:
    >>> from torchrl_bv.experiment import closed_loop, evaluate
    >>> closed_loop.evaluate_task is evaluate.evaluate_task
    True
"""

from torchrl_bv.experiment.evaluate import (
    EVALUATION_FILE,
    EVALUATION_FORMAT,
    YARDSTICKS,
    YARDSTICKS_DIR,
    check_evaluate_config,
    evaluate_task,
    find_evaluable_runs,
    load_world_model,
    summarise_episodes,
)

__all__ = [
    "EVALUATION_FILE",
    "EVALUATION_FORMAT",
    "YARDSTICKS",
    "YARDSTICKS_DIR",
    "check_evaluate_config",
    "evaluate_task",
    "find_evaluable_runs",
    "load_world_model",
    "summarise_episodes",
]
