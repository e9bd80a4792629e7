"""One epoch of twin meta-optimised training vs one epoch of single-model training.

Both run on the same ~49,000 transitions, mini-batches of 64, t-Adam lr 1e-4, the
reference world model (3 x 100 ReLU); validation is a ~14,700-transition split. Two
model shapes (``--model``, default both, one after the other):

* ``single``: LunarLander-sized (8-D observation, 2-D action, i.e. 10-D in / 8-D out;
  the training split of ~70,000), one ``GaussianWorldModel``;
* ``multi``: MPE predator-prey-sized, a ``MultiGroupWorldModel`` of the groups
  ``adversary`` (3 agents, 16-D) and ``agent`` (1 agent, 14-D), 5 discrete actions, one
  alpha for all agents.

* twin: ``TwinMetaOptimizer.train_epoch`` - both twins trained on the same batches, the
  meta-objective evaluated for both twins, the REINFORCE step on the meta-policy, the
  winner copy and the kept model's validation statistics;
* single: ``FixedAlphaTrainer.train_epoch`` with a fixed alpha - one model, the same loop,
  its meta-objective and validation statistics.

Epochs are interleaved (order alternating) and the ratios of the median and of the minimum
epoch times are printed (target: <= 1.25); on a shared machine the minimum is the less
disturbed estimate. ``--vectorize vmap`` measures the generic torch.vmap twins
instead of the default (agent-batched twins).

``--compile`` adds the same two trainers with ``compile=True`` (every mini-batch's step one
``torch.compile``'d graph, compiled in the warm-up epoch, whose time is printed), interleaved
with the eager ones, and prints twin / single of the compiled trainers (targets: <= 1.25
LunarLander, <= 1.35 MPE) and compiled / eager of each (target: single <= 0.7).
``--baseline`` adds twins that score as before issue #23's last round (``twin-3pass``,
``twin-c-3pass``): the kept twin's validation statistics from a pass over the validation
data of their own (now read from the pass that scores it, bit for bit the same numbers), so
the ratio before and after is measured side by side in one run.
``--device cuda`` runs everything on the GPU.

Run: ``python benchmarks/bench_twin_epoch.py [--model single|multi|both] [--repeats 3]
[--meta weighted|openloop] [--compile] [--baseline] [--device cpu]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict

from torchrl_bv.meta import OpenLoopNLL, TwinMetaOptimizer, WeightedMeanWorst
from torchrl_bv.modules import GaussianWorldModel, MultiGroupWorldModel
from torchrl_bv.objectives import IDMOLoss
from torchrl_bv.trainers import FixedAlphaTrainer

OBS, ACT, HIDDEN, BATCH, LR = 8, 2, 100, 64, 1e-4
EPISODE = 200
GROUPS = {"adversary": (3, 16), "agent": (1, 14)}  # name: (agents, observation dim)
MOVES = 5


class ThreePassTwins(TwinMetaOptimizer):
    """The twins as they scored before: the kept twin's validation statistics in a pass
    of their own (``--baseline``)."""

    def _shares_statistics(self) -> bool:
        return False


def make_data(n: int, seed: int) -> TensorDict:
    """Chained episodes of ``EPISODE`` steps with smooth nonlinear dynamics."""
    g = torch.Generator().manual_seed(seed)
    episodes = -(-n // EPISODE)
    obs = torch.empty(episodes, EPISODE + 1, OBS)
    obs[:, 0] = torch.randn(episodes, OBS, generator=g)
    act = torch.rand(episodes, EPISODE, ACT, generator=g) * 2 - 1
    for t in range(EPISODE):
        s = obs[:, t]
        nxt = s + 0.05 * torch.tanh(s.roll(1, -1)) + 0.02 * torch.randn(s.shape, generator=g)
        nxt[:, :2] += 0.05 * act[:, t]
        obs[:, t + 1] = nxt
    step = torch.arange(EPISODE).expand(episodes, EPISODE)
    episode = torch.arange(episodes).unsqueeze(-1).expand(episodes, EPISODE)
    td = TensorDict(
        {
            "observation": obs[:, :-1].reshape(-1, OBS),
            "action": act.reshape(-1, ACT),
            ("next", "observation"): obs[:, 1:].reshape(-1, OBS),
            "episode": episode.reshape(-1),
            "step": step.reshape(-1),
        },
        batch_size=[episodes * EPISODE],
    )
    return td[:n]


def make_multi_data(n: int, seed: int) -> TensorDict:
    """MPE-shaped chained episodes: every agent moves by its discrete action, plus drift."""
    g = torch.Generator().manual_seed(seed)
    episodes = -(-n // EPISODE)
    moves = torch.tensor([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    td = TensorDict(batch_size=[episodes * EPISODE])
    for group, (agents, dim) in GROUPS.items():
        obs = torch.empty(episodes, EPISODE + 1, agents, dim)
        obs[:, 0] = torch.randn(episodes, agents, dim, generator=g)
        act = torch.randint(MOVES, (episodes, EPISODE, agents), generator=g)
        for t in range(EPISODE):
            s = obs[:, t]
            nxt = s + 0.05 * torch.tanh(s.roll(1, -1)) + 0.02 * torch.randn(s.shape, generator=g)
            nxt[..., :2] += 0.05 * moves[act[:, t]]
            obs[:, t + 1] = nxt
        td[group, "observation"] = obs[:, :-1].reshape(-1, agents, dim)
        td[group, "action"] = act.reshape(-1, agents)
        td["next", group, "observation"] = obs[:, 1:].reshape(-1, agents, dim)
    td["step"] = torch.arange(EPISODE).expand(episodes, EPISODE).reshape(-1)
    td["episode"] = torch.arange(episodes).unsqueeze(-1).expand(episodes, EPISODE).reshape(-1)
    return td[:n]


def make_model(kind: str) -> GaussianWorldModel | MultiGroupWorldModel:
    """The reference world model for ``kind`` (``"single"`` or ``"multi"``), seeded."""
    torch.manual_seed(0)
    if kind == "single":
        return GaussianWorldModel(OBS, ACT, hidden_sizes=(HIDDEN,) * 3)
    groups = {
        group: GaussianWorldModel(
            dim,
            MOVES,
            group=group,
            n_agents=agents,
            discrete_actions=True,
            hidden_sizes=(HIDDEN,) * 3,
        )
        for group, (agents, dim) in GROUPS.items()
    }
    return MultiGroupWorldModel(groups)


def run(kind: str, args: argparse.Namespace) -> None:
    """Times twin and single epochs of one model shape, interleaved, and prints the ratios."""
    device = torch.device(args.device)
    data = make_data if kind == "single" else make_multi_data
    train = data(args.samples, 0).to(device)
    val = data(args.val_samples, 1).to(device)
    if args.meta == "weighted":
        meta = WeightedMeanWorst(0.5)
    else:
        meta = OpenLoopNLL(horizon=10, num_sequences=256, seed=0)

    def model() -> GaussianWorldModel | MultiGroupWorldModel:
        return make_model(kind).to(device).fit_normalizer(train)

    def single(compile: bool) -> FixedAlphaTrainer:  # noqa: A002
        loss = IDMOLoss(model(), alpha=0.5).to(device)
        return FixedAlphaTrainer(loss, meta, lr=LR, batch_size=BATCH, compile=compile)

    def twin(compile: bool, cls: type = TwinMetaOptimizer) -> TwinMetaOptimizer:  # noqa: A002
        loss = IDMOLoss(model()).to(device)
        return cls(loss, meta, lr=LR, batch_size=BATCH, vectorize=args.vectorize, compile=compile)

    trainers = {"single": single(False), "twin": twin(False)}
    if args.baseline:
        trainers["twin-3pass"] = twin(False, ThreePassTwins)
    if args.compile:
        trainers.update({"single-c": single(True), "twin-c": twin(True)})
        if args.baseline:
            trainers["twin-c-3pass"] = twin(True, ThreePassTwins)
    small = train[: 4 * BATCH]  # warm-up: allocator, autograd, optimiser state, windows
    for name, trainer in trainers.items():  # and the compilation
        start = time.perf_counter()
        trainer.train_epoch(small, val)
        step = getattr(trainer, "_compiled_step", None)
        if step is not None:
            if step.failed:
                raise SystemExit(f"{name}: {step.failed}")
            print(
                f"{name}: warm-up epoch {time.perf_counter() - start:.1f} s "
                f"(compilation {step.compiled.compile_seconds:.1f} s)"
            )

    wall = {name: [] for name in trainers}
    cpu = {name: [] for name in trainers}
    names = list(trainers)
    for r in range(args.repeats):
        for name in names if r % 2 == 0 else names[::-1]:
            if device.type == "cuda":
                torch.cuda.synchronize()
            start_wall, start_cpu = time.perf_counter(), time.thread_time()
            trainers[name].train_epoch(train, val)
            if device.type == "cuda":
                torch.cuda.synchronize()
            cpu[name].append(time.thread_time() - start_cpu)
            wall[name].append(time.perf_counter() - start_wall)
    steps = -(-args.samples // BATCH)
    print(
        f"model={kind}, device={device}, threads={args.threads}, meta={meta!r}, "
        f"twins={trainers['twin'].vectorize}, {args.repeats} interleaved repeats"
    )
    for name in names:
        med = statistics.median(wall[name])
        print(
            f"{name:>6}: median epoch {med:.3f} s wall ({1e6 * med / steps:.0f} us/step), "
            f"{statistics.median(cpu[name]):.3f} s CPU; wall of each repeat: "
            + ", ".join(f"{v:.3f}" for v in wall[name])
        )
    pairs = [("twin", "single", "twin / single", " (target <= 1.25)")]
    if args.baseline:
        pairs.append(("twin-3pass", "single", "twin / single before (3 passes)", ""))
    if args.compile:
        target = 1.25 if kind == "single" else 1.35
        pairs += [
            ("twin-c", "single-c", "compiled twin / compiled single", f" (target <= {target})"),
            ("single-c", "single", "single compiled / eager", " (target <= 0.7)"),
            ("twin-c", "twin", "twin compiled / eager", ""),
        ]
        if args.baseline:
            pairs.append(("twin-c-3pass", "single-c", "compiled twin / single before", ""))
    for a, b, what, target in pairs:
        for label, times in (("wall", wall), ("CPU", cpu)):
            ratio = statistics.median(times[a]) / statistics.median(times[b])
            best = min(times[a]) / min(times[b])
            print(
                f"{kind}: ratio {what} ({label} time): {ratio:.3f} of medians, "
                f"{best:.3f} of minima{target}"
            )
    if args.compile:
        graphs = {n: t._compiled_step.compiled.graphs for n, t in trainers.items() if "-c" in n}
        print(f"{kind}: compiled graphs per trainer after all epochs {graphs} (1: no recompile)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", choices=["single", "multi", "both"], default="both")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--samples", type=int, default=49_000)
    parser.add_argument("--val-samples", type=int, default=14_700)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--meta", choices=["weighted", "openloop"], default="weighted")
    parser.add_argument("--vectorize", choices=["auto", "batched", "vmap"], default="auto")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--compile", action="store_true", help="add compile=True trainers")
    parser.add_argument("--baseline", action="store_true", help="add the 3-pass twins of before")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for kind in ("single", "multi") if args.model == "both" else (args.model,):
        run(kind, args)


if __name__ == "__main__":
    main()
