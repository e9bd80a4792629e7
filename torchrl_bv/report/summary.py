"""Per-condition summaries (mean and 95% CI over seeds) and their Markdown tables."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

from torchrl_bv.names import LOG_KEYS
from torchrl_bv.report.runs import RunRecord
from torchrl_bv.report.stats import mean_ci95

__all__ = [
    "Condition",
    "TEST_METRICS",
    "VALIDATION_METRICS",
    "group_runs",
    "markdown_table",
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


@dataclass
class Condition:
    """The runs of one (environment, method, meta-objective setting), one per seed."""

    env: str
    method: str
    setting: str
    runs: list[RunRecord] = field(default_factory=list)
    stats: dict[str, tuple[float, float, int]] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """``method (setting)``, as in the figures."""
        return f"{self.method} ({self.setting})"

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


def group_runs(runs: Iterable[RunRecord]) -> list[Condition]:
    """Groups runs by (environment, method, setting), in a stable readable order."""
    groups: dict[tuple[str, str, str], Condition] = {}
    for run in runs:
        key = (run.env, run.method, run.setting)
        groups.setdefault(key, Condition(*key)).runs.append(run)
    method_order = {"Mean": 0, "Worst": 1, "IDMO": 2, "SPMO": 3, "IDMO+MO": 4, "SPMO+MO": 5}
    return sorted(
        groups.values(),
        key=lambda c: (
            c.env,
            method_order.get(c.family, 9),
            c.family,
            -1.0 if c.alpha is None else c.alpha,
            c.method,
            _setting_order(c.setting),
        ),
    )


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


def format_stat(mean: float, ci: float, n: int) -> str:
    """``mean ± ci`` with 4 significant digits (``-`` when missing).

    Examples:
        >>> format_stat(1.23456, 0.0123, 10)
        '1.235 ± 0.0123'
        >>> format_stat(2.0, float("nan"), 1)
        '2'
        >>> format_stat(float("nan"), float("nan"), 0)
        '-'
    """
    if n == 0 or math.isnan(mean):
        return "-"
    if math.isnan(ci):
        return f"{mean:.4g}"
    return f"{mean:.4g} ± {ci:.3g}"


def markdown_table(conditions: Sequence[Condition], metrics: Sequence[tuple[str, str]]) -> str:
    """A Markdown table: one row per condition, one ``mean ± CI95`` column per metric."""
    header = ["env", "method", "meta-objective", "seeds", *[title for title, _ in metrics]]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for cond in conditions:
        cells = [cond.env, cond.method, cond.setting, str(len(cond.runs))]
        cells += [format_stat(*cond.stats[key]) for _, key in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
