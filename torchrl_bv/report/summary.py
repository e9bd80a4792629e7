"""Per-condition summaries (mean and 95% CI over seeds) and their Markdown tables.

A condition is every run of one experiment: equal environment, method, meta-objective and
:func:`~torchrl_bv.report.runs.experiment_settings` (the whole resolved config but the
seed and what does not change the experiment), so that only seeds are pooled. Conditions
that differ in more than the method and meta-objective are told apart by a variant in their
label, the settings in which they differ from most runs of the report (:func:`group_runs`).
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from torchrl_bv.experiment.errors import RunDirectoryError
from torchrl_bv.names import LOG_KEYS
from torchrl_bv.report.runs import RunRecord
from torchrl_bv.report.stats import ci_interval, mean_ci95

__all__ = [
    "BOUNDS",
    "Condition",
    "TEST_METRICS",
    "VALIDATION_METRICS",
    "final_epochs",
    "format_stat",
    "group_runs",
    "markdown_table",
    "reference_settings",
    "summarise",
]

# (column title, logged scalar name): averaged over the final epochs of each run.
VALIDATION_METRICS: tuple[tuple[str, str], ...] = (
    ("alpha-bar", LOG_KEYS.mean("alpha")),
    ("val meta-objective", LOG_KEYS.val_meta),
    ("val mean NLL", "val_nll_mean"),
    ("val worst NLL", "val_nll_worst"),
    ("train mean-branch share", "train_mean_branch"),
)
# (column title, results.json "test" entry).
TEST_METRICS: tuple[tuple[str, str], ...] = (
    ("test mean NLL", "nll_mean"),
    ("test worst NLL", "nll_worst"),
    ("test open-loop NLL H=1", "open_loop_nll_h1"),
    ("test open-loop NLL H=10", "open_loop_nll_h10"),
)
# Valid range of the bounded quantities: their 95% CI is clipped to it (tables and figures).
BOUNDS: dict[str, tuple[float, float]] = {
    LOG_KEYS.mean("alpha"): (0.0, 1.0),
    LOG_KEYS.train_mean_branch: (0.0, 1.0),
}


@dataclass
class Condition:
    """The runs of one experiment (environment, method, meta-objective, settings), one per seed.

    Attributes:
        env: environment id.
        method: the method label of the runs, with the condition's variant in parentheses
            when it has one (``IDMO+MO (model.hidden_sizes=[200,200], optimizer=Adam)``).
        setting: the meta-objective label (``w=0.5``, ``H=10``).
        runs: the runs, one per seed.
        stats: metric -> ``(mean, ci95, n)`` over seeds (:func:`summarise`).
        variant: the settings in which the condition differs from most runs of the report
            (empty when it does not), as ``key=value`` joined by commas.
        variant_keys: the settings keys the variant names.
    """

    env: str
    method: str
    setting: str
    runs: list[RunRecord] = field(default_factory=list)
    stats: dict[str, tuple[float, float, int]] = field(default_factory=dict)
    variant: str = ""
    variant_keys: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        """``method (setting)``, or ``method (setting; variant)``, as in the figures."""
        if self.variant:
            return f"{self.runs[0].method} ({self.setting}; {self.variant})"
        return f"{self.method} ({self.setting})"

    @property
    def grid_name(self) -> str:
        """The family with the variant, the name of a fixed-alpha grid (``SPMO``)."""
        return f"{self.family} ({self.variant})" if self.variant else self.family

    @property
    def family(self) -> str:
        """The recipe's method label, without the fixed alpha or meta-lr variant."""
        return self.runs[0].family

    @property
    def alpha(self) -> float | None:
        """The fixed alpha of a fixed-alpha condition (None otherwise)."""
        return self.runs[0].alpha


def _setting_order(setting: str) -> tuple[str, float]:
    name, _, value = setting.partition("=")
    try:
        return name, float(value)
    except ValueError:
        return setting, 0.0


# Settings keys already in a condition's name: the method label (family, fixed alpha, meta
# lr) and the meta-objective label (w or H) show them.
_IN_THE_NAME = (
    "method.",
    "loss._target_",
    "loss.alpha",
    "meta.optimizer.lr",
    "meta_objective._target_",
    "meta_objective.w",
    "meta_objective.horizon",
)
_ABSENT = "<unset>"


def _in_the_name(key: str) -> bool:
    return any(key == k or (k.endswith(".") and key.startswith(k)) for k in _IN_THE_NAME)


def _scope(key: str, run: RunRecord) -> tuple:
    """The runs a settings key is compared over, as ``(env, *where)``.

    A loss's keys over the runs of that loss, ``meta.*`` over the meta-optimised runs (the
    policy's ranges over the method), the meta-objective's over that objective, the rest
    over the environment.
    """
    if key.startswith("loss."):
        where: tuple = ("loss", run.settings.get("loss._target_"), run.settings.get("method.name"))
    elif key.startswith("meta.policy.ranges."):
        where = ("ranges", run.family)
    elif key.startswith("meta."):
        where = ("meta",)
    elif key.startswith("meta_objective."):
        where = ("meta_objective", run.meta_objective.get("_target_"))
    else:
        where = ()
    return (run.env, *where)


def _show_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        if value and all(
            isinstance(v, tuple) and len(v) == 2 and isinstance(v[0], str) for v in value
        ):  # a mapping
            return "{" + ",".join(f"{k}:{_show_value(v)}" for k, v in value) + "}"
        return "[" + ",".join(_show_value(v) for v in value) + "]"
    return str(value)


def _show(key: str, value: Any) -> str:
    """``key=value`` compactly: ``optimizer=Adam`` for ``optimizer._target_=torch.optim.Adam``."""
    if key.endswith("._target_"):
        key = key[: -len("._target_")]
        if value != _ABSENT:
            value = str(value).rsplit(".", 1)[-1]
    if value == _ABSENT:
        return f"{key} unset"
    return f"{key}={_show_value(value)}"


def _references(runs: Sequence[RunRecord]) -> dict[tuple, Any]:
    """(scope, key) -> the value most runs of the scope have (absent when tied)."""
    keys = sorted({k for r in runs for k in r.settings if not _in_the_name(k)})
    votes: dict[tuple, Counter] = defaultdict(Counter)
    for run in runs:
        for key in keys:
            if run.applies(key):
                votes[(_scope(key, run), key)][run.settings.get(key, _ABSENT)] += 1
    references = {}
    for where, counter in votes.items():
        (top, n), *rest = counter.most_common(2) + [(None, -1)]
        if n > rest[0][1]:
            references[where] = top
    return references


def reference_settings(conditions: Sequence[Condition]) -> dict[str, list[str]]:
    """Env -> the ``key=value`` of the most common setup that variants are told apart from.

    Only the keys some variant of the environment names are listed.

    Examples:
        >>> from pathlib import Path
        >>> def run(seed, epochs):
        ...     return RunRecord(Path(f"r{seed}_{epochs}"), "ll", "Mean", False, "w=0.5", {}, seed,
        ...                      settings={"train.epochs": epochs})
        >>> conditions = group_runs([run(0, 4), run(1, 4), run(0, 20)])
        >>> [(c.method, len(c.runs)) for c in conditions]
        [('Mean', 2), ('Mean (train.epochs=20)', 1)]
        >>> reference_settings(conditions)
        {'ll': ['train.epochs=4']}
    """
    runs = [r for c in conditions for r in c.runs]
    references = _references(runs)
    out: dict[str, list[str]] = {}
    for cond in conditions:
        run = cond.runs[0]
        for key in cond.variant_keys:
            where = (_scope(key, run), key)
            if where in references:
                shown = _show(key, references[where])
                if where[0][1:]:  # a scoped key: say over which runs
                    shown += f" ({_scope_text(where[0])})"
                if shown not in out.setdefault(cond.env, []):
                    out[cond.env].append(shown)
    return out


def _scope_text(where: tuple) -> str:
    kind = where[1]
    if kind == "loss":
        return f"runs of {str(where[2]).rsplit('.', 1)[-1] if where[2] else where[3]}"
    if kind == "ranges":
        return f"{where[2]} runs"
    if kind == "meta":
        return "meta-optimised runs"
    return f"{str(where[2]).rsplit('.', 1)[-1]} runs"


def _assign_variants(conditions: list[Condition]) -> None:
    """Sets each condition's variant: its settings that differ from the most common ones."""
    runs = [r for c in conditions for r in c.runs]
    references = _references(runs)
    keys = sorted({k for r in runs for k in r.settings if not _in_the_name(k)})
    for cond in conditions:
        run = cond.runs[0]
        shown = [
            k
            for k in keys
            if run.applies(k)
            and references.get((_scope(k, run), k), object()) != run.settings.get(k, _ABSENT)
        ]
        cond.variant_keys = shown
    # Conditions still sharing a name (they differ in a key their names hide): every key
    # in which they differ.
    named: dict[tuple, list[Condition]] = defaultdict(list)
    for cond in conditions:
        named[(cond.env, cond.method, cond.setting, tuple(cond.variant_keys))].append(cond)
    for same in named.values():
        if len(same) > 1:
            keys_all = sorted({k for c in same for k in c.runs[0].settings})
            differ = [
                k for k in keys_all if len({c.runs[0].settings.get(k, _ABSENT) for c in same}) > 1
            ]
            for cond in same:
                cond.variant_keys = sorted({*cond.variant_keys, *differ})
    for cond in conditions:
        run = cond.runs[0]
        cond.variant = ", ".join(_show(k, run.settings.get(k, _ABSENT)) for k in cond.variant_keys)
        if cond.variant:
            cond.method = f"{run.method} ({cond.variant})"


def group_runs(runs: Iterable[RunRecord]) -> list[Condition]:
    """Groups runs into conditions, one run per seed, in a stable readable order.

    Runs are one condition when their environment, method, meta-objective setting and
    :attr:`~torchrl_bv.report.runs.RunRecord.settings` are equal. A condition that differs
    from the others in more than its method and meta-objective gets a variant: the settings
    in which it differs from most runs of the report (``model.hidden_sizes=[200,200],
    optimizer=Adam``); where no value is the most common, every condition names its own.

    Raises:
        RunDirectoryError: two runs of one condition have the same seed (one line naming
            both run directories).
    """
    groups: dict[tuple, Condition] = {}
    for run in runs:
        key = (run.env, run.method, run.setting, tuple(sorted(run.settings.items(), key=str)))
        groups.setdefault(key, Condition(run.env, run.method, run.setting)).runs.append(run)
    conditions = list(groups.values())
    _assign_variants(conditions)
    for cond in conditions:
        seen: dict[int, RunRecord] = {}
        for run in cond.runs:
            if run.seed in seen:
                raise RunDirectoryError(
                    f"{seen[run.seed].path} and {run.path}: two runs of the condition "
                    f"{cond.label} with seed {run.seed}; a report pools only seeds, so "
                    "report them apart (move one out of the directory)."
                )
            seen[run.seed] = run
    method_order = {"Mean": 0, "Worst": 1, "IDMO": 2, "SPMO": 3, "IDMO+MO": 4, "SPMO+MO": 5}
    return sorted(
        conditions,
        key=lambda c: (
            c.env,
            method_order.get(c.family, 9),
            c.family,
            c.variant,
            -1.0 if c.alpha is None else c.alpha,
            c.method,
            _setting_order(c.setting),
        ),
    )


def final_epochs(runs: Iterable[RunRecord], last_epochs: int, *, unit: bool = True) -> str:
    """How many final epochs were averaged per run: ``final 5 epochs``, ``final 3-5 epochs``.

    A run with fewer logged epochs than ``last_epochs`` contributes all of them.

    Examples:
        >>> from pathlib import Path
        >>> run = RunRecord(Path("r"), "ll", "Mean", False, "w=0.5", {}, 0,
        ...                 scalars={"val_meta": {0: 1.0, 1: 0.5, 2: 0.4}})
        >>> final_epochs([run], 5), final_epochs([run], 2), final_epochs([run], 1)
        ('final 3 epochs', 'final 2 epochs', 'final epoch')
        >>> final_epochs([run], 5, unit=False)
        '3'
    """
    counts = sorted({min(last_epochs, r.logged_epochs) for r in runs if r.logged_epochs})
    counts = counts or [last_epochs]
    n = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    if not unit:
        return n
    return "final epoch" if n == "1" else f"final {n} epochs"


def summarise(conditions: Sequence[Condition], last_epochs: int) -> list[Condition]:
    """Fills ``condition.stats[name] = (mean, ci95, n)`` over seeds for every metric.

    A validation metric of a run is its mean over the final ``last_epochs`` epochs; a test
    metric is the run's ``results.json`` entry. Runs lacking a metric are left out of it.
    """
    for cond in conditions:
        per_metric: dict[str, list[float]] = defaultdict(list)
        for run in cond.runs:
            for _, name in VALIDATION_METRICS:
                values = run.last(name, last_epochs)
                if values:
                    per_metric[name].append(sum(values) / len(values))
            for _, name in TEST_METRICS:
                per_metric["test/" + name].append(run.test_metric(name))
        for _, name in VALIDATION_METRICS:
            cond.stats[name] = mean_ci95(per_metric[name])
        for _, name in TEST_METRICS:
            cond.stats["test/" + name] = mean_ci95(per_metric["test/" + name])
    return list(conditions)


def format_stat(
    mean: float, ci: float, n: int, *, bounds: tuple[float, float] | None = None
) -> str:
    """``mean ± ci`` with 4 significant digits (``-`` when missing).

    For a bounded quantity (``bounds``, its valid range) an interval that crosses a bound
    is clipped to it and written ``mean [low, high]``.

    Examples:
        >>> format_stat(1.23456, 0.0123, 10)
        '1.235 ± 0.0123'
        >>> format_stat(2.0, float("nan"), 1)
        '2'
        >>> format_stat(float("nan"), float("nan"), 0)
        '-'
        >>> format_stat(0.25, 2.99, 2, bounds=(0.0, 1.0))
        '0.25 [0, 1]'
        >>> format_stat(0.25, 0.1, 5, bounds=(0.0, 1.0))
        '0.25 ± 0.1'
    """
    if n == 0 or math.isnan(mean):
        return "-"
    if math.isnan(ci):
        return f"{mean:.4g}"
    if bounds is not None and (mean - ci < bounds[0] or mean + ci > bounds[1]):
        lo, hi = ci_interval(mean, ci, bounds)
        return f"{mean:.4g} [{lo:.3g}, {hi:.3g}]"
    return f"{mean:.4g} ± {ci:.3g}"


def markdown_table(
    conditions: Sequence[Condition],
    metrics: Sequence[tuple[str, str]],
    *,
    last_epochs: int | None = None,
) -> str:
    """A Markdown table: one row per condition, one ``mean ± CI95`` column per metric.

    With ``last_epochs`` (validation metrics, averaged over the final epochs of each run), an
    ``epochs`` column says how many final epochs were averaged. A metric of :data:`BOUNDS`
    has its interval clipped to the valid range (:func:`format_stat`).
    """
    header = ["env", "method", "meta-objective", "seeds"]
    header += [] if last_epochs is None else ["epochs"]
    header += [title for title, _ in metrics]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for cond in conditions:
        cells = [cond.env, cond.method, cond.setting, str(len(cond.runs))]
        if last_epochs is not None:
            cells.append(final_epochs(cond.runs, last_epochs, unit=False))
        cells += [format_stat(*cond.stats[key], bounds=BOUNDS.get(key)) for _, key in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
