"""Which offline objective predicts control: rank correlations of objectives and closed-loop scores.

Reads the runs of ``benchmarks/study_control.sh OUT`` (nothing is trained or flown here):
every model directory below the given directories that holds both a ``results.json``
(``torchrl-bv train``) and an ``evaluation.json`` (``torchrl-bv evaluate``). For each
model:

* its **offline objectives**: every ``meta_objective_<name>`` entry of ``results.json``'s
  ``test`` (the run's ``val_objectives`` scored on the test split; the study presets
  ``recipes/study/*_control.yaml`` track eq. 17 at w = 0, 0.5, 1 and eq. 18 at H = 1, 10,
  each utopia-shifted and raw, and the open-loop error, the raw-space MSE of the mean
  rollout, at H = 1, 10), described from the run's ``config.yaml``. **Lower is better**
  for every one of them;
* its **closed-loop scores**: the episode means of ``evaluation.json``'s ``summary``
  (:data:`SCORES`: LunarLander return and the graded outcome, final distance to the pad,
  final speed, steps to the first leg contact; predator-prey capture rate and captures
  per episode), each with the sign that makes **higher better** (+1: return, capture rate,
  captures; -1: final distance, final speed, steps to leg contact).

For every (objective, score) pair and environment it prints the **alignment**

    rho = Spearman(-objective, sign * score)

(ties get average ranks), so ``rho = +1`` means the objective orders the models exactly as
control does (the lowest objective flies best) and ``rho = -1`` the reverse, with a
percentile bootstrap 95% CI that resamples models with replacement (``--resamples``,
default 2000, seeded by ``--seed``; a resample in which either side is constant has no
rank correlation and is left out, the count of those kept is in the JSON). Models whose
objective or score is missing (``None``: non-finite in training, or an older
``evaluation.json``) are left out of that pair (``n`` is the models used). Besides all
models of an environment (``all``), the fixed-alpha grid alone (``grid``: runs whose
loss kept a fixed alpha) is ranked when it has at least 3 models.

Usage::

    python benchmarks/bench_control_alignment.py OUT/ll OUT/pp [--resamples 2000] [--seed 0]
        [--json alignment.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf
from scipy.stats import rankdata

RESULTS_FILE = "results.json"
EVALUATION_FILE = "evaluation.json"
CONFIG_FILE = "config.yaml"
OBJECTIVE_PREFIX = "meta_objective_"
#: Closed-loop scores per environment: (summary key of evaluation.json, sign, title); the
#: sign makes higher better.
SCORES: dict[str, tuple[tuple[str, int, str], ...]] = {
    "lunar_lander": (
        ("return_mean", 1, "return"),
        ("final_distance_mean", -1, "-final distance"),
        ("final_speed_mean", -1, "-final speed"),
        ("air_steps_mean", -1, "-steps to leg contact"),
    ),
    "predator_prey": (
        ("capture_rate", 1, "capture rate"),
        ("captures_mean", 1, "captures"),
    ),
}
MIN_GRID_MODELS = 3


# ------------------------------------------------------------------ statistics
def spearman_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman's rho of every row pair of ``x`` and ``y`` (``[B, n]``), ties at average ranks.

    The Pearson correlation of the average ranks (scipy's ``rankdata``); NaN for a row in
    which either side is constant.

    Examples:
        >>> spearman_rows(np.array([[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]]),
        ...               np.array([[3.0, 2.0, 1.0], [1.0, 2.0, 3.0]])).tolist()
        [-1.0, nan]
    """
    rx = rankdata(np.atleast_2d(x), axis=-1)
    ry = rankdata(np.atleast_2d(y), axis=-1)
    rx = rx - rx.mean(-1, keepdims=True)
    ry = ry - ry.mean(-1, keepdims=True)
    norm = np.sqrt((rx * rx).sum(-1) * (ry * ry).sum(-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = (rx * ry).sum(-1) / norm
    return np.where(norm > 0, rho, np.nan)


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation of two samples (average ranks for ties; NaN if constant).

    Examples:
        >>> spearman([1, 2, 3, 4], [10, 30, 20, 40])  # one swapped pair: 1 - 6*2/(4*15)
        0.8
    """
    return float(spearman_rows(np.asarray(x, float)[None], np.asarray(y, float)[None])[0])


def bootstrap_spearman(
    x: Sequence[float], y: Sequence[float], *, resamples: int = 2000, seed: int = 0
) -> dict[str, Any]:
    """Spearman's rho with a percentile bootstrap 95% CI over resampled pairs (models).

    ``resamples`` draws of ``n`` indices with replacement from ``numpy.random.default_rng
    (seed)``; the CI is the 2.5 and 97.5 percentiles of the resamples' rho, those in which
    a side is constant left out (``valid``: how many were kept).

    Examples:
        >>> out = bootstrap_spearman([1, 2, 3, 4, 5], [2, 1, 4, 3, 5], resamples=200, seed=0)
        >>> out["rho"], out["n"], out["lo"] <= out["rho"] <= out["hi"]
        (0.8, 5, True)
    """
    xs, ys = np.asarray(x, float), np.asarray(y, float)
    n = len(xs)
    out: dict[str, Any] = {"rho": spearman(xs, ys) if n >= 2 else math.nan, "n": n}
    out |= {"lo": math.nan, "hi": math.nan, "valid": 0, "resamples": resamples}
    if n < 3 or resamples < 1:
        return out
    idx = np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    rhos = spearman_rows(xs[idx], ys[idx])
    rhos = rhos[np.isfinite(rhos)]
    if rhos.size:
        lo, hi = np.percentile(rhos, [2.5, 97.5])
        out |= {"lo": float(lo), "hi": float(hi), "valid": int(rhos.size)}
    return out


# ------------------------------------------------------------------ models
@dataclass
class Model:
    """One trained model with its offline objectives (test split) and closed-loop scores."""

    path: Path
    env: str
    method: str
    seed: int | None
    alpha: float | None
    objectives: dict[str, float | None]
    scores: dict[str, float | None]
    settings: dict[str, Any] = field(default_factory=dict)


def describe(node: dict[str, Any]) -> str:
    """A short description of a meta-objective node of ``val_objectives``.

    Examples:
        >>> describe({"_target_": "torchrl_bv.meta.OpenLoopNLL", "horizon": 10, "shift": "none"})
        'eq. 18 H=10 raw'
        >>> describe({"_target_": "torchrl_bv.meta.WeightedMeanWorst", "w": 0.5})
        'eq. 17 w=0.5 utopia'
    """
    target = str(node.get("_target_", "")).rsplit(".", 1)[-1]
    shift = "raw" if node.get("shift", "utopia") == "none" else "utopia"
    if target == "WeightedMeanWorst":
        return f"eq. 17 w={float(node.get('w', 0.5)):g} {shift}"
    if target == "OpenLoopNLL":
        return f"eq. 18 H={int(node.get('horizon', 1))} {shift}"
    if target == "OpenLoopError":
        return f"open-loop MSE H={int(node.get('horizon', 1))}"
    return target or "?"


def _number(value: Any) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def load_model(run_dir: Path) -> tuple[Model, dict[str, str]]:
    """The model of a run directory and the descriptions of its objectives (by name)."""
    results = json.loads((run_dir / RESULTS_FILE).read_text())
    evaluation = json.loads((run_dir / EVALUATION_FILE).read_text())
    cfg: dict[str, Any] = {}
    if (run_dir / CONFIG_FILE).is_file():
        loaded = OmegaConf.to_container(OmegaConf.load(run_dir / CONFIG_FILE), resolve=False)
        cfg = loaded if isinstance(loaded, dict) else {}
    env = str(evaluation.get("settings", {}).get("env") or results.get("env") or cfg.get("env"))
    test = results.get("test") or {}
    objectives = {
        k[len(OBJECTIVE_PREFIX) :]: _number(v)
        for k, v in test.items()
        if k.startswith(OBJECTIVE_PREFIX)
    }
    nodes = cfg.get("val_objectives") or {}
    order = [name for name in nodes if name in objectives]  # the preset's order
    objectives = {
        name: objectives[name] for name in [*order, *sorted(set(objectives) - set(order))]
    }
    descriptions = {name: describe(dict(nodes[name])) for name in objectives if name in nodes}
    summary = evaluation.get("summary") or {}
    scores = {key: _number(summary.get(key)) for key, _, _ in SCORES.get(env, ())}
    method = cfg.get("method") or {}
    alpha = (cfg.get("loss") or {}).get("alpha")
    fixed = not bool(method.get("meta", True)) and alpha is not None
    seed = results.get("seed", cfg.get("seed"))
    label = str(results.get("method") or method.get("label") or evaluation.get("method") or "?")
    model = Model(
        path=run_dir,
        env=env,
        method=f"{label} alpha={float(alpha):g}" if fixed else label,
        seed=None if seed is None else int(seed),
        alpha=float(alpha) if fixed else None,
        objectives=objectives,
        scores=scores,
        settings=dict(evaluation.get("settings") or {}),
    )
    return model, descriptions


def find_models(directories: Sequence[Path]) -> tuple[list[Model], dict[str, str]]:
    """Every model (a ``results.json`` beside an ``evaluation.json``) below the directories."""
    models, descriptions, seen = [], {}, set()
    for directory in directories:
        for path in sorted(Path(directory).rglob(EVALUATION_FILE)):
            run_dir = path.parent
            if not (run_dir / RESULTS_FILE).is_file() or run_dir.resolve() in seen:
                continue  # a yardstick (no model), or given twice
            seen.add(run_dir.resolve())
            model, described = load_model(run_dir)
            models.append(model)
            descriptions.update(described)
    return models, descriptions


# ------------------------------------------------------------------ alignment
def alignment(
    models: Sequence[Model], env: str, *, resamples: int = 2000, seed: int = 0
) -> dict[str, dict[str, dict[str, Any]]]:
    """``{objective: {score key: bootstrap_spearman(-objective, sign * score)}}`` of ``env``."""
    names = list(dict.fromkeys(name for m in models for name in m.objectives))  # config order
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for name in names:
        row = {}
        for key, sign, _ in SCORES.get(env, ()):
            pairs = [
                (-m.objectives[name], sign * m.scores[key])  # type: ignore[operator]
                for m in models
                if m.objectives.get(name) is not None and m.scores.get(key) is not None
            ]
            xs, ys = [p[0] for p in pairs], [p[1] for p in pairs]
            row[key] = bootstrap_spearman(xs, ys, resamples=resamples, seed=seed)
        table[name] = row
    return table


def _differing_settings(models: Sequence[Model]) -> list[str]:
    keys = sorted({k for m in models for k in m.settings} - {"policy"})
    return [
        k for k in keys if len({json.dumps(m.settings.get(k), sort_keys=True) for m in models}) > 1
    ]


def _cell(stat: dict[str, Any]) -> str:
    if math.isnan(stat["rho"]):
        return f"n/a (n={stat['n']})"
    if math.isnan(stat["lo"]):
        return f"{stat['rho']:+.2f} (n={stat['n']})"
    return f"{stat['rho']:+.2f} [{stat['lo']:+.2f}, {stat['hi']:+.2f}]"


def markdown(
    env: str, subset: str, table: dict[str, dict[str, dict[str, Any]]], descriptions: dict
) -> list[str]:
    """The Markdown table of one environment and subset of models."""
    scores = SCORES.get(env, ())
    if not table:
        return [
            f"### {env}: {subset}",
            "",
            "No offline objective: these runs' results.json hold no meta_objective_<name> "
            "(train them with a study preset that tracks val_objectives, e.g. study="
            f"{env}_control).",
            "",
        ]
    n = max((s["n"] for row in table.values() for s in row.values()), default=0)
    lines = [
        f"### {env}: {subset} ({n} models)",
        "",
        "| objective | what | " + " | ".join(title for _, _, title in scores) + " |",
        "|---|---|" + "---|" * len(scores),
    ]
    for name, row in table.items():
        cells = [_cell(row[key]) for key, _, _ in scores]
        lines.append(f"| {name} | {descriptions.get(name, '')} | " + " | ".join(cells) + " |")
    return lines + [""]


def run(directories: Sequence[Path], *, resamples: int, seed: int) -> tuple[dict, list[str]]:
    """The alignment of every environment found below ``directories``: (JSON record, lines)."""
    models, descriptions = find_models(directories)
    if not models:
        raise SystemExit(
            "no model found: expected run directories with results.json and evaluation.json "
            f"below {', '.join(map(str, directories))}"
        )
    lines = [
        "Alignment rho = Spearman(-objective, sign * score): +1 = the objective (lower is "
        "better) orders the models as closed-loop control does (score signs: higher is "
        "better; distance, speed and steps to leg contact enter negated). Cells: rho "
        f"[95% percentile bootstrap CI over models, {resamples} resamples, seed {seed}].",
        "",
    ]
    record: dict[str, Any] = {
        "settings": {"resamples": resamples, "seed": seed, "confidence": 0.95},
        "convention": "rho = Spearman(-objective, sign * score); objectives: lower is better",
        "scores": {env: {k: s for k, s, _ in scores} for env, scores in SCORES.items()},
        "objectives": descriptions,
        "environments": {},
    }
    for env in sorted({m.env for m in models}):
        env_models = [m for m in models if m.env == env]
        differing = _differing_settings(env_models)
        if differing:
            lines += [
                f"Warning: the {env} evaluations differ in {', '.join(differing)}: their "
                "scores are not on the same episodes.",
                "",
            ]
        subsets = {"all": env_models}
        grid = [m for m in env_models if m.alpha is not None]
        if len(grid) >= MIN_GRID_MODELS and len(grid) < len(env_models):
            subsets["grid"] = grid
        out: dict[str, Any] = {
            "models": [
                {
                    "path": str(m.path),
                    "method": m.method,
                    "seed": m.seed,
                    "alpha": m.alpha,
                    "objectives": m.objectives,
                    "scores": m.scores,
                }
                for m in env_models
            ],
            "subsets": {},
        }
        for subset, chosen in subsets.items():
            table = alignment(chosen, env, resamples=resamples, seed=seed)
            out["subsets"][subset] = table
            lines += markdown(env, subset, table, descriptions)
        record["environments"][env] = out
    return record, lines


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: prints the tables and writes ``--json``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="study directories (OUT/ll, OUT/pp)")
    parser.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    parser.add_argument("--json", type=Path, default=None, help="write the numbers here")
    args = parser.parse_args(argv)
    if args.resamples < 0:
        parser.error(f"--resamples: expected an integer >= 0, got {args.resamples}")
    record, lines = run(args.dirs, resamples=args.resamples, seed=args.seed)
    print("\n".join(lines))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_json_safe(record), indent=2) + "\n")
        print(f"written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
