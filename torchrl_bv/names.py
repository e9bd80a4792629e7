"""Names shared by training, the report and the command line, declared once.

Log names, run-directory files and result keys live here, in a module that imports nothing
heavy (no torch), so that ``torchrl-bv report`` and ``tune`` can read run directories
without loading torch, and every producer and consumer spells a name the same way.

Examples:
    >>> LOG_KEYS.val_meta, LOG_KEYS.mean("alpha"), LOG_KEYS.tracked("h10")
    ('val_meta', 'alpha_mean', 'val_h10')
    >>> RESULTS_FILE, EVALUATION_FILE, MBRL_FILE
    ('results.json', 'evaluation.json', 'mbrl.json')
    >>> ONLINE_KEYS.env_steps, ONLINE_KEYS.open_loop(10)
    ('env_steps', 'model_open_loop_nll_h10')
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "CHECKPOINTS_DIR",
    "CONFIG_FILE",
    "EVALUATION_FILE",
    "LOGS_DIR",
    "LOG_KEYS",
    "MBRL_DATASET_DIR",
    "MBRL_FILE",
    "ONLINE_KEYS",
    "ONLINE_METADATA",
    "RESULTS_FILE",
    "TEST_META_OBJECTIVE",
    "EpochLogKeys",
    "OnlineRecordKeys",
]

CONFIG_FILE = "config.yaml"  # a run's resolved configuration
RESULTS_FILE = "results.json"  # test-split metrics, written last: marks a finished run
EVALUATION_FILE = "evaluation.json"  # closed-loop episodes (``torchrl-bv evaluate``)
LOGS_DIR = "logs"  # torchrl CSVLogger scalars, one CSV per metric (step = epoch)
CHECKPOINTS_DIR = "checkpoints"
MBRL_FILE = "mbrl.json"  # online model-based RL (``torchrl-bv mbrl``): one record per iteration
MBRL_DATASET_DIR = "dataset"  # the run's own dataset of ``torchrl-bv mbrl``, grown every iteration
# The entry of a dataset's ``metadata.json`` ``collection`` that records its online growth
# (``torchrl_bv.data.online``): the starting transitions and every appended iteration.
ONLINE_METADATA = "online"
# results.json "test" entry of the run's meta-objective; f"{...}_{name}" for val_objectives
TEST_META_OBJECTIVE = "meta_objective"


@dataclass(frozen=True)
class EpochLogKeys:
    """Names of the per-epoch statistics (logger scalars, step = epoch).

    Hyperparameters are logged as ``f"{name}_mean"`` / ``f"{name}_sample"`` /
    ``f"{name}_concentration"`` for every name of the meta-policy (``alpha_mean``,
    ``alpha_sample``, ``alpha_concentration`` for the default policy).

    Attributes:
        epoch: index of the finished epoch (0-based).
        meta_base: meta-objective of the base twin (trained with the policy mean), in the
            epoch's last round (averaged over agents with ``per_agent``).
        meta_sample: the same for the first sample twin (trained with a drawn value).
        meta_delta: ``meta_sample - meta_base`` (the REINFORCE advantage; NaN if skipped).
        winner_sample: share of the epoch's decisions (rounds, and agents with
            ``per_agent``) won by a sample twin (``1.0``: its parameters were kept).
        policy_updated: share of the epoch's meta rounds in which the policy took a step.
        nonfinite_base: ``1.0`` when the base twin's loss or meta-objective was NaN/inf.
        nonfinite_sample: same for a sample twin.
        meta_rounds: meta rounds in the epoch (1 unless ``meta_every`` is set).
        train_nll_mean: mean over the epoch's batches of the kept model's batch-mean NLL.
        train_nll_worst: mean over the epoch's batches of the kept model's batch-worst NLL.
        val_meta: meta-objective of the kept model on the validation data.
        val_nll_mean: mean raw NLL of the kept model over the validation data.
        val_nll_worst: worst raw NLL of the kept model over the validation data.
        train_mean_branch: share of the epoch's mini-batches (and model columns) on the
            mean branch of a loss with a switch, SPMO's ``L_mean >= alpha L_worst``
            (fixed-alpha trainer only; absent for losses without one).
        meta_env_steps: real-environment steps the meta-objective ran in this epoch, over
            all its rounds and twins (a closed-loop meta-objective,
            :class:`~torchrl_bv.meta.ClosedLoopScore`; absent for the others). The run's
            total is the sum over epochs.
        meta_planning_seconds: CPU seconds the meta-objective's planner took in this epoch
            (as ``meta_env_steps``).
    """

    epoch: str = "epoch"
    meta_base: str = "meta_base"
    meta_sample: str = "meta_sample"
    meta_delta: str = "meta_delta"
    winner_sample: str = "winner_sample"
    policy_updated: str = "policy_updated"
    nonfinite_base: str = "nonfinite_base"
    nonfinite_sample: str = "nonfinite_sample"
    meta_rounds: str = "meta_rounds"
    train_nll_mean: str = "train_nll_mean"
    train_nll_worst: str = "train_nll_worst"
    val_meta: str = "val_meta"
    val_nll_mean: str = "val_nll_mean"
    val_nll_worst: str = "val_nll_worst"
    train_mean_branch: str = "train_mean_branch"
    meta_env_steps: str = "meta_env_steps"
    meta_planning_seconds: str = "meta_planning_seconds"

    @staticmethod
    def tracked(name: str) -> str:
        """Log name of a tracked validation objective (``val_objectives``), ``"val_<name>"``."""
        return f"val_{name}"

    @staticmethod
    def mean(name: str) -> str:
        """Log name of a hyperparameter's policy mean, e.g. ``"alpha_mean"``."""
        return f"{name}_mean"

    @staticmethod
    def sample(name: str) -> str:
        """Log name of a hyperparameter's sampled value, e.g. ``"alpha_sample"``."""
        return f"{name}_sample"

    @staticmethod
    def concentration(name: str) -> str:
        """Log name of the policy's total concentration ``a + b`` for a hyperparameter.

        How narrowly the policy explores: the spread of its draws shrinks as it grows.
        """
        return f"{name}_concentration"


LOG_KEYS = EpochLogKeys()


@dataclass(frozen=True)
class OnlineRecordKeys:
    """Keys of one iteration's record in ``mbrl.json`` (:class:`~torchrl_bv.trainers.OnlineLoop`).

    Beside these, a record holds the closed-loop metrics of the iteration's episodes,
    named by the environment registry (``Metric.summary_key``: ``success_rate``,
    ``crashed_rate``, ``return_mean``, ... ; ``capture_rate``, ``captures_mean``, ...).

    Attributes:
        iteration: the iteration (0-based).
        env_steps: real-environment steps flown by the loop so far (this iteration's
            episodes included; the starting dataset is not counted).
        episodes: real episodes flown by the loop so far.
        transitions: transitions of the run's dataset after the iteration's append.
        epoch: epochs trained after the iteration (the CSV logs' last step + 1).
        model_nll_mean: raw one-step NLL of the model that planned the iteration's
            episodes, along them (mean over their transitions, nats).
        alpha_mean: alpha-bar after the iteration's training (the meta-policy mean; a
            fixed method's coefficient), as logged in ``alpha_mean.csv``.
        hyperparameters: every hyperparameter's ``<name>_mean`` after the iteration.
        val_nll_mean: validation NLL of the model after the iteration's training.
        planning_cpu_seconds_per_step: planning CPU time per real step of the iteration.
        wall_seconds: wall time of the iteration's collection.
        timing: the keys that are measurements of time, not results (they differ between
            an uninterrupted run and a resumed one).
    """

    iteration: str = "iteration"
    env_steps: str = "env_steps"
    episodes: str = "episodes"
    transitions: str = "transitions"
    epoch: str = "epoch"
    model_nll_mean: str = "model_nll_mean"
    alpha_mean: str = "alpha_mean"
    hyperparameters: str = "hyperparameters"
    val_nll_mean: str = "val_nll_mean"
    planning_cpu_seconds_per_step: str = "planning_cpu_seconds_per_step"
    wall_seconds: str = "wall_seconds"

    @property
    def timing(self) -> tuple[str, ...]:
        """The timing keys (``planning_cpu_seconds_per_step``, ``wall_seconds``)."""
        return (self.planning_cpu_seconds_per_step, self.wall_seconds)

    @staticmethod
    def open_loop(horizon: int) -> str:
        """The model's raw NLL ``horizon`` steps ahead along the episodes it planned."""
        return f"model_open_loop_nll_h{int(horizon)}"


ONLINE_KEYS = OnlineRecordKeys()
