"""Does the meta-optimiser find alpha? Synthetic reach of the meta-policy, and real LunarLander.

Two parts (issue #9, "Benchmark"):

* **synthetic** (default, seconds; policy only, no world model): a meta-objective with a
  known optimum, ``L(alpha) = |alpha - alpha*| + eps``, ``eps ~ N(0, noise_std^2)`` drawn
  afresh for every evaluation (default ``noise_std = 0.02``), ``alpha*`` in {0.1, 0.5, 0.9}.
  Every meta round is what ``TwinMetaOptimizer._round`` does with the twins replaced by
  ``L``: ``K`` draws ``alpha_k ~ pi`` (``BetaMetaPolicy.sample``), the base twin
  ``alpha-bar = E[pi]`` as the baseline of each, ``dL_k = L(alpha_k) - L(alpha-bar)`` and
  one t-Adam step (``BetaMetaPolicy.make_optimizer``) on
  ``mean_k (dL_k / sigma) * sum_i log pi(alpha_k)_i`` (``BetaMetaPolicy.reinforce_objective``,
  ``sigma`` the size of the run's first nonzero ``dL``). The budget is
  ``--epochs`` (200, the reference profile) epochs of ``R`` rounds each (``R = 1``: one
  round per epoch, the reference; ``R > 1``: ``meta_every`` = batches / R). Printed per
  variant and ``alpha*``, over the seeds: epochs until ``alpha-bar`` first gets within
  ``--tol`` (0.05) of ``alpha*`` (target <= 100 at K = 1, R = 1, for all three), the share of
  the remaining epochs it stays within ``tol``, and the final ``alpha-bar``. Variants: the
  default policy (``parametrization="mean_concentration"``) at K = 1 and K > 1 and at
  R = 1 and R > 1, the old ``"concentrations"`` form as the baseline, meta lr 1e-4,
  3e-4, 1e-3 at K = 1, and the raw-``dL`` step (``scale_delta=False``) at each lr.
  Then a *noise replay* per meta lr: one comparison of size ``--noise-delta`` (1e-6)
  pointing down, then ``--replay-rounds`` (50) consistent ones of size 1e-2 pointing up
  (``dL = -+size`` for a draw above / below alpha-bar); printed: alpha-bar after the first
  comparison and at the end, with the ``dL`` scale and raw.

* **real** (``--real``; hours of CPU at full scale, resumable): LunarLander,
  ``dataset.size = 20000`` transitions collected once into ``--cache-dir``, split
  70/21/9 by episode (split seed = run seed, as the recipes do), the reference world model
  (``GaussianWorldModel(8, 2)``, 3 x 100 ReLU), t-Adam lr 1e-4, batch 64, ``--epochs``
  epochs (100), seeds ``--seeds`` (0 1 2).

  (a) fixed-alpha SPMO grid (``FixedAlphaTrainer``, ``SPMOLoss(alpha, beta=1e-4)``), alpha in
  ``--grid`` (0 0.25 0.5 0.75 1), one run per alpha and seed. Every epoch records the
  validation raw NLL mean/worst and the utopia-shifted eq. 17 at w = 0 and w = 1; eq. 17 is
  linear in w, so ``(1 - w) J(0) + w J(1)`` scores the run for every w in ``--w`` from one
  run (final-``--last``-epoch mean, 5). It also records the share of mini-batches on SPMO's
  worst branch (``alpha L_worst > L_mean``, i.e. ``1 - spmo_mean_branch``).
  (b) twin meta-optimiser (``TwinMetaOptimizer``, SPMO+MO, default policy, meta lr
  ``--meta-lr`` 1e-4, ``--num-samples`` K, ``--meta-every`` N) with meta-objective
  ``WeightedMeanWorst(w)`` (utopia-shifted, the default), one run per w and seed, scored
  the same way.

  Printed per w: the grid's best alpha per seed, the learned final alpha-bar per seed, both
  validation objectives, and the two targets (learned alpha-bar within one grid step of the
  grid's best alpha; its validation objective above the grid's best by no more than the
  seed-to-seed standard deviation of that best). Every finished run writes a JSON summary
  into ``--out-dir``; a restart skips finished runs, so ``--shard I --num-shards N`` spreads
  the runs over N processes and a last plain ``--real`` run prints the tables.

Run::

    python benchmarks/bench_meta_reach.py                      # synthetic part
    python benchmarks/bench_meta_reach.py --replay-only        # only the noise replay
    python benchmarks/bench_meta_reach.py --real --epochs 100  # real part (resumable)
    python benchmarks/bench_meta_reach.py --real --twin-loss idmo --grid-loss idmo --w 0.5
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from pathlib import Path

import torch

from torchrl_bv.meta import BetaMetaPolicy

DEFAULT_CACHE = Path(os.environ.get("TORCHRL_BV_CACHE", "~/.cache/torchrl_bv")).expanduser()


# ----------------------------------------------------------------------------- synthetic


def _sd(values: list[float]) -> float:
    """Sample standard deviation, 0 for a single value (one seed)."""
    return statistics.stdev(values) if len(values) > 1 else 0.0


def synthetic_run(
    target: float,
    *,
    seed: int,
    epochs: int,
    rounds_per_epoch: int,
    num_samples: int,
    meta_lr: float,
    noise_std: float,
    parametrization: str,
    scaled: bool = True,
) -> list[float]:
    """``alpha-bar`` after every epoch (``epochs`` values) of one synthetic meta run."""
    torch.manual_seed(seed)  # the policy's hidden initialisation
    policy = BetaMetaPolicy(
        {"alpha": (0.0, 1.0)},
        init_mean=0.5,
        parametrization=parametrization,
        scale_delta=scaled,
    )
    optimizer = policy.make_optimizer(lr=meta_lr)
    draws = torch.Generator().manual_seed(seed)  # the twins' draws of alpha
    noise = torch.Generator().manual_seed(10_000 + seed)  # the meta-objective's noise

    def meta_objective(alpha: torch.Tensor) -> torch.Tensor:
        eps = noise_std * torch.randn(alpha.shape, generator=noise, dtype=torch.float64)
        return (alpha.double() - target).abs() + eps

    trajectory = []
    for _ in range(epochs):
        for _ in range(rounds_per_epoch):
            with torch.no_grad():
                mean = policy.mean().detach()  # [n]
            samples = torch.stack([policy.sample(generator=draws) for _ in range(num_samples)])
            # dL_k = L(alpha_k) - L(alpha-bar): the base twin is every sample's baseline.
            delta = meta_objective(samples[:, 0]) - meta_objective(mean.expand(num_samples))
            objective = policy.reinforce_objective(samples, delta[:, None])
            optimizer.zero_grad()
            objective.backward()
            optimizer.step()
        with torch.no_grad():
            trajectory.append(float(policy.mean()[0]))
    return trajectory


def noise_replay(
    *, meta_lr: float, first: float, later: float, rounds: int, seed: int, scaled: bool
) -> list[float]:
    """``alpha-bar`` before and after every round of the noise replay (``rounds + 2`` values).

    One comparison of size ``first`` that prefers a lower alpha, then ``rounds`` of size
    ``later`` that prefer a higher one. A comparison says only which side is better:
    ``dL = +size`` for a draw on the worse side of alpha-bar, ``-size`` on the better side.
    """
    torch.manual_seed(seed)
    policy = BetaMetaPolicy(init_mean=0.5, scale_delta=scaled)
    optimizer = policy.make_optimizer(lr=meta_lr)
    draws = torch.Generator().manual_seed(seed)
    trajectory = [float(policy.mean().detach()[0])]
    for t in range(1 + rounds):
        sample = policy.sample(generator=draws)
        side = 1.0 if float(sample[0]) > trajectory[-1] else -1.0  # above alpha-bar: +1
        delta = first * side if t == 0 else -later * side  # first: lower better; then higher
        objective = policy.reinforce_objective(sample[None], torch.tensor([[delta]]))
        optimizer.zero_grad()
        objective.backward()
        optimizer.step()
        trajectory.append(float(policy.mean().detach()[0]))
    return trajectory


def reach(trajectory: list[float], target: float, tol: float) -> tuple[int | None, float]:
    """(first epoch, 1-based, within ``tol``, or None; share of the later epochs within)."""
    inside = [abs(a - target) <= tol for a in trajectory]
    if not any(inside):
        return None, math.nan
    first = inside.index(True)
    rest = inside[first + 1 :]
    return first + 1, (sum(rest) / len(rest) if rest else 1.0)


def synthetic(args: argparse.Namespace) -> dict:
    """Runs and prints every synthetic variant; returns the summary."""
    base = dict(
        num_samples=1, rounds_per_epoch=1, meta_lr=1e-4, par="mean_concentration", scaled=True
    )
    variants = [
        ("default K=1 R=1", base),
        (f"default K={args.k} R=1", {**base, "num_samples": args.k}),
        (f"default K=1 R={args.rounds}", {**base, "rounds_per_epoch": args.rounds}),
        (
            f"default K={args.k} R={args.rounds}",
            {**base, "num_samples": args.k, "rounds_per_epoch": args.rounds},
        ),
        ("old concentrations K=1 R=1", {**base, "par": "concentrations"}),
        (
            f"old concentrations K={args.k} R=1",
            {**base, "par": "concentrations", "num_samples": args.k},
        ),
    ]
    for lr in args.meta_lrs:
        if lr != 1e-4:
            variants.append((f"default K=1 R=1 lr={lr:g}", {**base, "meta_lr": lr}))
            variants.append(
                (
                    f"old concentrations K=1 R=1 lr={lr:g}",
                    {**base, "par": "concentrations", "meta_lr": lr},
                )
            )
    for lr in args.meta_lrs:  # the step before the dL scale (scale_delta=False)
        variants.append(
            (f"default K=1 R=1 raw dL lr={lr:g}", {**base, "meta_lr": lr, "scaled": False})
        )
    print(
        f"synthetic: L(alpha) = |alpha - alpha*| + N(0, {args.noise_std}^2), t-Adam, "
        f"{args.epochs} epochs of R rounds, tol {args.tol}, seeds {args.synthetic_seeds}"
    )
    print(
        "| variant | meta lr | alpha* | epochs to reach (per seed) | median | reached | "
        "share inside after | final alpha-bar (mean ± sd) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    summary = {"noise_std": args.noise_std, "tol": args.tol, "epochs": args.epochs, "rows": []}
    for label, v in variants:
        for target in args.targets:
            firsts, shares, finals = [], [], []
            for seed in range(args.synthetic_seeds):
                traj = synthetic_run(
                    target,
                    seed=seed,
                    epochs=args.epochs,
                    rounds_per_epoch=v["rounds_per_epoch"],
                    num_samples=v["num_samples"],
                    meta_lr=v["meta_lr"],
                    noise_std=args.noise_std,
                    parametrization=v["par"],
                    scaled=v["scaled"],
                )
                first, share = reach(traj, target, args.tol)
                firsts.append(first)
                shares.append(share)
                finals.append(traj[-1])
            reached = [f for f in firsts if f is not None]
            median = statistics.median(reached) if len(reached) == len(firsts) else None
            inside = [s for s in shares if not math.isnan(s)]
            row = {
                "variant": label,
                **v,
                "target": target,
                "first_epoch": firsts,
                "share_inside_after": shares,
                "final_alpha": finals,
            }
            summary["rows"].append(row)
            print(
                f"| {label} | {v['meta_lr']:g} | {target} | "
                + " ".join("-" if f is None else str(f) for f in firsts)
                + f" | {'-' if median is None else median} | {len(reached)}/{len(firsts)} | "
                + (f"{statistics.mean(inside):.2f}" if inside else "-")
                + f" | {statistics.mean(finals):.3f} ± {_sd(finals):.3f} |"
            )
    summary["noise_replay"] = replay_table(args)
    return summary


def replay_table(args: argparse.Namespace) -> list[dict]:
    """Prints and returns the noise replay (see the module docstring) per meta lr."""
    print(
        f"\nnoise replay: 1 comparison of size {args.noise_delta:g} preferring a lower alpha, "
        f"then {args.replay_rounds} of size 1e-2 preferring a higher one; alpha-bar from 0.5, "
        f"seeds {args.synthetic_seeds}"
    )
    print("| dL | meta lr | after the first (per seed) | at the end (per seed) | end mean |")
    print("|---|---|---|---|---|")
    rows = []
    for scaled in (True, False):
        for lr in args.meta_lrs:
            runs = [
                noise_replay(
                    meta_lr=lr,
                    first=args.noise_delta,
                    later=1e-2,
                    rounds=args.replay_rounds,
                    seed=seed,
                    scaled=scaled,
                )
                for seed in range(args.synthetic_seeds)
            ]
            after, end = [r[1] for r in runs], [r[-1] for r in runs]
            rows.append({"scaled": scaled, "meta_lr": lr, "after_first": after, "end": end})
            print(
                f"| {'scaled' if scaled else 'raw'} | {lr:g} | "
                + " ".join(f"{a:.3f}" for a in after)
                + " | "
                + " ".join(f"{a:.3f}" for a in end)
                + f" | {statistics.mean(end):.3f} |"
            )
    return rows


# ----------------------------------------------------------------------------- real
def load_splits(args: argparse.Namespace, seed: int):
    """The cached LunarLander dataset (collected once), split 70/21/9 by episode."""
    from torchrl_bv.data import collect_lunar_lander, load_dataset, split_by_episode

    path = Path(args.cache_dir).expanduser() / f"lunar_lander_{args.size}_seed{args.data_seed}"
    if not (path / "metadata.json").exists():
        collect_lunar_lander(
            path, size=args.size, seed=args.data_seed, overwrite=True, progress=False
        )
    data = load_dataset(path, env_name="lunar_lander").data
    data = data.to_tensordict() if hasattr(data, "to_tensordict") else data
    return split_by_episode(data, fractions=(0.7, 0.21, 0.09), seed=seed)


def make_loss(kind: str, model, alpha: float):
    from torchrl_bv.objectives import IDMOLoss, SPMOLoss

    if kind == "spmo":
        return SPMOLoss(model, alpha=alpha, beta=1e-4)
    return IDMOLoss(model, alpha=alpha)


def worst_branch_recorder(loss, record: list[float]) -> None:
    """Records, per mini-batch, the share of columns on SPMO's worst branch (alpha Lw > Lm)."""
    from torchrl_bv.objectives import functional as F

    objective = loss.objective

    def recording(nll, mask=None, alpha=None, beta=None):
        with torch.no_grad():
            shifted, _ = F.utopia_shift(nll, mask, loss.utopia)
            mean, worst = F.column_mean(shifted, mask), F.column_worst(shifted, mask)
            a = loss.alpha if alpha is None else alpha
            record.append(1.0 - float(F.spmo_mean_branch(mean, worst, a)))
        return objective(nll, mask, alpha, beta)

    loss.objective = recording


def real_run(args: argparse.Namespace, spec: dict) -> dict:
    """Trains one grid or twin run and returns its summary (per-epoch curves included)."""
    from torchrl_bv.meta import TwinMetaOptimizer, WeightedMeanWorst
    from torchrl_bv.modules import GaussianWorldModel
    from torchrl_bv.trainers import FixedAlphaTrainer

    seed = spec["seed"]
    splits = load_splits(args, seed)
    train, val = splits.train, splits.validation
    torch.manual_seed(seed)
    model = GaussianWorldModel(8, 2, hidden_sizes=(100, 100, 100)).fit_normalizer(train)
    j0, j1 = WeightedMeanWorst(0.0), WeightedMeanWorst(1.0)  # utopia-shifted eq. 17
    branch: list[float] = []
    if spec["kind"] == "grid":
        loss = make_loss(spec["loss"], model, spec["alpha"])
        if spec["loss"] == "spmo":
            worst_branch_recorder(loss, branch)
        trainer = FixedAlphaTrainer(loss, lr=1e-4, batch_size=64, seed=seed)
    else:
        loss = make_loss(spec["loss"], model, 0.5)
        trainer = TwinMetaOptimizer(
            loss,
            WeightedMeanWorst(spec["w"]),
            lr=1e-4,
            meta_lr=spec["meta_lr"],
            batch_size=64,
            num_samples=spec["num_samples"],
            meta_every=spec["meta_every"],
            seed=seed,
        )
    curves = {k: [] for k in ("alpha_mean", "val_nll_mean", "val_nll_worst", "j0", "j1")}
    extra = {k: [] for k in ("winner_sample", "meta_delta", "meta_rounds", "worst_branch")}
    start = time.perf_counter()
    for _ in range(args.epochs):
        first = len(branch)
        stats = trainer.train_epoch(train, val)
        with torch.no_grad():
            curves["j0"].append(j0(trainer.world_model, val))
            curves["j1"].append(j1(trainer.world_model, val))
        for k in ("alpha_mean", "val_nll_mean", "val_nll_worst"):
            curves[k].append(stats[k])
        for k in ("winner_sample", "meta_delta", "meta_rounds"):
            if k in stats:
                extra[k].append(stats[k])
        if branch:
            extra["worst_branch"].append(statistics.mean(branch[first:]))
    last = slice(-args.last, None)
    return {
        **spec,
        "epochs": args.epochs,
        "seconds": time.perf_counter() - start,
        "final_alpha": curves["alpha_mean"][-1],
        "j0_last": statistics.mean(curves["j0"][last]),
        "j1_last": statistics.mean(curves["j1"][last]),
        "worst_branch_share": statistics.mean(branch) if branch else None,
        "curves": curves,
        **{k: v for k, v in extra.items() if v},
    }


def run_name(spec: dict) -> str:
    if spec["kind"] == "grid":
        return f"grid_{spec['loss']}_a{spec['alpha']:g}_s{spec['seed']}_e{spec['epochs']}"
    extra = "" if spec["num_samples"] == 1 else f"_k{spec['num_samples']}"
    extra += "" if spec["meta_every"] is None else f"_n{spec['meta_every']}"
    extra += "" if spec["meta_lr"] == 1e-4 else f"_lr{spec['meta_lr']:g}"
    return f"twin_{spec['loss']}_w{spec['w']:g}{extra}_s{spec['seed']}_e{spec['epochs']}"


def real_specs(args: argparse.Namespace) -> list[dict]:
    specs = []
    for seed in args.seeds:
        if not args.skip_grid:
            for alpha in args.grid:
                specs.append(dict(kind="grid", loss=args.grid_loss, alpha=alpha, seed=seed))
        if not args.skip_twin:
            for w in args.w:
                specs.append(
                    dict(
                        kind="twin",
                        loss=args.twin_loss,
                        w=w,
                        seed=seed,
                        meta_lr=args.meta_lr,
                        num_samples=args.num_samples,
                        meta_every=args.meta_every,
                    )
                )
    for spec in specs:
        spec["epochs"] = args.epochs
    return specs


def real(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    torch.set_num_threads(1)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    specs = real_specs(args)
    mine = specs[args.shard :: args.num_shards]
    todo = [s for s in mine if not (out / f"{run_name(s)}.json").exists()]
    load_splits(args, args.seeds[0])  # collect once, before any run
    for spec in tqdm(todo, desc="runs", disable=not args.progress):
        summary = real_run(args, spec)
        path = out / f"{run_name(spec)}.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(summary))
        tmp.replace(path)
    done = {run_name(s): out / f"{run_name(s)}.json" for s in specs}
    missing = [n for n, p in done.items() if not p.exists()]
    if missing:
        print(f"{len(missing)} of {len(specs)} runs not finished yet (other shards?): {missing}")
        return {}
    runs = {n: json.loads(p.read_text()) for n, p in done.items()}
    return report(args, specs, runs)


def report(args: argparse.Namespace, specs: list[dict], runs: dict) -> dict:
    """Prints the grid vs twin tables and the targets; returns the summary."""
    grid = {(s["alpha"], s["seed"]): runs[run_name(s)] for s in specs if s["kind"] == "grid"}
    twin = {(s["w"], s["seed"]): runs[run_name(s)] for s in specs if s["kind"] == "twin"}

    def objective(run: dict, w: float) -> float:
        return (1 - w) * run["j0_last"] + w * run["j1_last"]

    def raw_objective(run: dict, w: float) -> float:
        """Eq. 17 on raw NLL (``shift="none"``), from the recorded validation mean/worst."""
        mean = statistics.mean(run["curves"]["val_nll_mean"][-args.last :])
        worst = statistics.mean(run["curves"]["val_nll_worst"][-args.last :])
        return (1 - w) * mean + w * worst

    print(
        f"\nreal LunarLander: size {args.size}, {args.epochs} epochs, seeds {args.seeds}, "
        f"grid {args.grid_loss} alpha {args.grid}, twins {args.twin_loss}+MO meta lr "
        f"{args.meta_lr:g} K={args.num_samples} meta_every={args.meta_every}; validation "
        f"eq. 17 (utopia-shifted), mean of the last {args.last} epochs"
    )
    summary = {"scale": {k: getattr(args, k) for k in ("size", "epochs", "seeds", "grid", "w")}}
    if grid:
        print("\ngrid: validation eq. 17 per alpha (mean over seeds) and SPMO worst-branch share")
        print(
            "| alpha | " + " | ".join(f"w={w:g}" for w in args.w) + " | worst-branch share | "
            "val NLL mean / worst (last) |"
        )
        print("|---" * (len(args.w) + 3) + "|")
        for alpha in args.grid:
            rs = [grid[(alpha, s)] for s in args.seeds]
            share = [r["worst_branch_share"] for r in rs if r["worst_branch_share"] is not None]
            cells = [f"{statistics.mean(objective(r, w) for r in rs):.3f}" for w in args.w]
            cells.append(f"{statistics.mean(share):.3f}" if share else "-")
            cells.append(
                f"{statistics.mean(r['curves']['val_nll_mean'][-1] for r in rs):.2f} / "
                f"{statistics.mean(r['curves']['val_nll_worst'][-1] for r in rs):.2f}"
            )
            print(f"| {alpha:g} | " + " | ".join(cells) + " |")
        summary["grid"] = {
            f"{a:g}": {
                "worst_branch_share": [grid[(a, s)]["worst_branch_share"] for s in args.seeds],
                "objective": {
                    f"{w:g}": [objective(grid[(a, s)], w) for s in args.seeds] for w in args.w
                },
            }
            for a in args.grid
        }
    if grid and twin:
        steps = [b - a for a, b in zip(sorted(args.grid), sorted(args.grid)[1:])]
        step = min(steps) if steps else 0.25
        print(
            "\n| w | grid's best alpha (seeds) | learned alpha-bar (seeds) | grid best J | "
            "twin J | within a grid step | J within sd | all targets |"
        )
        print("|---|---|---|---|---|---|---|---|")
        summary["compare"] = {}
        for w in args.w:
            best_alpha, best_j, learned, twin_j = [], [], [], []
            for s in args.seeds:
                a = min(args.grid, key=lambda a: objective(grid[(a, s)], w))
                best_alpha.append(a)
                best_j.append(objective(grid[(a, s)], w))
                learned.append(twin[(w, s)]["final_alpha"])
                twin_j.append(objective(twin[(w, s)], w))
            sd = _sd(best_j)
            close = [abs(x - a) <= step + 1e-9 for x, a in zip(learned, best_alpha)]
            good = [t - b <= sd for t, b in zip(twin_j, best_j)]
            print(
                f"| {w:g} | {' / '.join(f'{a:g}' for a in best_alpha)} | "
                f"{' / '.join(f'{a:.2f}' for a in learned)} | "
                f"{' / '.join(f'{j:.2f}' for j in best_j)} (sd {sd:.2f}) | "
                f"{' / '.join(f'{j:.2f}' for j in twin_j)} | {sum(close)}/{len(close)} | "
                f"{sum(good)}/{len(good)} | {'yes' if all(close) and all(good) else 'no'} |"
            )
            summary["compare"][f"{w:g}"] = dict(
                grid_best_alpha=best_alpha,
                grid_best_j=best_j,
                grid_best_sd=sd,
                learned_alpha=learned,
                twin_j=twin_j,
                within_step=close,
                within_sd=good,
            )
    if grid:
        print(
            "\ngrid's best alpha per seed under the raw-NLL eq. 17 (shift='none'), for reference:"
        )
        for w in args.w:
            best = [
                min(args.grid, key=lambda a: raw_objective(grid[(a, s)], w)) for s in args.seeds
            ]
            print(f"w={w:g}: " + " / ".join(f"{a:g}" for a in best))
        summary["grid_best_alpha_raw"] = {
            f"{w:g}": [
                min(args.grid, key=lambda a: raw_objective(grid[(a, s)], w)) for s in args.seeds
            ]
            for w in args.w
        }
    if twin:
        print("\ntwins: alpha-bar at epochs 10 / 25 / 50 / last, winner-sample share")
        for (w, s), r in sorted(twin.items()):
            a = r["curves"]["alpha_mean"]
            marks = [a[min(e, len(a)) - 1] for e in (10, 25, 50, len(a))]
            print(
                f"w={w:g} seed {s}: "
                + " / ".join(f"{x:.3f}" for x in marks)
                + f", winner_sample {statistics.mean(r['winner_sample']):.2f}"
            )
        summary["twin"] = {
            f"w{w:g}_s{s}": {"alpha": r["curves"]["alpha_mean"], "j_last": objective(r, w)}
            for (w, s), r in twin.items()
        }
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # synthetic
    parser.add_argument("--targets", type=float, nargs="+", default=[0.1, 0.5, 0.9])
    parser.add_argument("--noise-std", type=float, default=0.02)
    parser.add_argument("--tol", type=float, default=0.05)
    parser.add_argument("--synthetic-seeds", type=int, default=5)
    parser.add_argument("--synthetic-epochs", type=int, default=200)
    parser.add_argument("--k", type=int, default=4, help="K of the K > 1 variants")
    parser.add_argument("--rounds", type=int, default=4, help="rounds per epoch (R > 1)")
    parser.add_argument("--meta-lrs", type=float, nargs="+", default=[1e-4, 3e-4, 1e-3])
    parser.add_argument("--noise-delta", type=float, default=1e-6, help="noise replay: first dL")
    parser.add_argument("--replay-rounds", type=int, default=50, help="noise replay: rounds after")
    parser.add_argument(
        "--replay-only", action="store_true", help="synthetic part: only the noise replay"
    )
    # real
    parser.add_argument("--real", action="store_true", help="run the LunarLander part")
    parser.add_argument("--size", type=int, default=20_000)
    parser.add_argument("--data-seed", type=int, default=0)
    parser.add_argument("--cache-dir", default=str(DEFAULT_CACHE / "bench_meta_reach"))
    parser.add_argument(
        "--out-dir", default=str(DEFAULT_CACHE / "bench_meta_reach" / "runs"), help="run JSONs"
    )
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--grid", type=float, nargs="+", default=[0.0, 0.25, 0.5, 0.75, 1.0])
    parser.add_argument("--w", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    parser.add_argument("--last", type=int, default=5, help="epochs averaged for the score")
    parser.add_argument("--grid-loss", choices=["spmo", "idmo"], default="spmo")
    parser.add_argument("--twin-loss", choices=["spmo", "idmo"], default="spmo")
    parser.add_argument("--meta-lr", type=float, default=1e-4)
    parser.add_argument("--num-samples", type=int, default=1)
    parser.add_argument("--meta-every", type=int, default=None)
    parser.add_argument("--skip-grid", action="store_true")
    parser.add_argument("--skip-twin", action="store_true")
    parser.add_argument("--shard", type=int, default=0)
    parser.add_argument("--num-shards", type=int, default=1)
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    parser.add_argument("--summary", default=None, help="write the summary JSON here")
    args = parser.parse_args()
    if args.real:
        summary = real(args)
    else:
        torch.set_num_threads(1)
        args.epochs = args.synthetic_epochs
        summary = {"noise_replay": replay_table(args)} if args.replay_only else synthetic(args)
    if args.summary and summary:
        Path(args.summary).parent.mkdir(parents=True, exist_ok=True)
        Path(args.summary).write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
