"""torchrl's ``PettingZooWrapper`` with a step that fills each agent group in one go.

:class:`StackedPettingZooWrapper` is :class:`torchrl.envs.PettingZooWrapper` (same specs,
reset, seeding, action handling and output) for parallel environments whose agents all
live for the whole episode, with neither action masks, infos nor a global state: the
reference's MPE ``simple_tag``. Its :meth:`~StackedPettingZooWrapper._step` stacks the
agents of a group with numpy and writes each group entry once, where torchrl's writes every
agent's entries one by one (through the spec's ``encode``) and deep-copies the observation and
info dicts to look for action masks; leaving that out saves about a quarter of a
collection step (``benchmarks/bench_collect.py``). The output is the same, bit for bit
(``tests/test_data_collect.py`` steps both side by side). For any other environment it runs
torchrl's step unchanged.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import PettingZooWrapper

__all__ = ["StackedPettingZooWrapper"]


class StackedPettingZooWrapper(PettingZooWrapper):
    """:class:`~torchrl.envs.PettingZooWrapper` with a stacked step (module docstring).

    Examples:
        >>> from torchrl_bv.data.mpe import simple_tag
        >>> module, _ = simple_tag()
        >>> env = StackedPettingZooWrapper(
        ...     module.parallel_env(continuous_actions=False), categorical_actions=True,
        ...     use_mask=False, return_state=False, seed=0)
        >>> env.stacked
        True
        >>> env.rollout(3)["next", "adversary", "observation"].shape
        torch.Size([3, 3, 16])
        >>> env.close()
    """

    @property
    def stacked(self) -> bool:
        """Whether :meth:`_step` takes the stacked path (else it is torchrl's)."""
        stacked = self.__dict__.get("_stacked")
        if stacked is None:
            groups = self.observation_spec.keys()
            stacked = (
                self.parallel
                and not self.use_mask
                and not self.return_state
                and not any(self.has_action_mask.values())
                and all(set(self.observation_spec[g].keys()) == {"observation"} for g in groups)
                and set(groups) == set(self.group_map)
            )
            self.__dict__["_stacked"] = stacked
        return stacked

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.stacked:
            return super()._step(tensordict)
        observations, rewards, terminations, truncations, _ = self._step_parallel(tensordict)
        out = self.cached_step_output_zero.clone()
        for group, agents in self.group_map.items():
            if any(agent not in observations for agent in agents):
                # as torchrl's step: an agent left, which needs use_mask=True
                raise ValueError(
                    "Dead agents found in the environment,"
                    " you need to set use_mask=True to allow this."
                )
            obs = out.get((group, "observation"))
            obs.copy_(torch.from_numpy(np.stack([observations[a] for a in agents])))
            out.get((group, "reward")).copy_(
                torch.tensor([[rewards[a]] for a in agents], dtype=torch.float32)
            )
            term = torch.tensor([[bool(terminations[a])] for a in agents])
            trunc = torch.tensor([[bool(truncations[a])] for a in agents])
            out.get((group, "terminated")).copy_(term)
            out.get((group, "truncated")).copy_(trunc)
            out.get((group, "done")).copy_(term | trunc)
        done, terminated, truncated = self._aggregate_done(out, use_any=self.done_on_any)
        out.set("done", done)
        out.set("terminated", terminated)
        out.set("truncated", truncated)
        return out
