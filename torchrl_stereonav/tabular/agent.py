"""The paper's tabular agent: map, table, exploration rule, learner and split trigger, wired."""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs import EnvBase

from torchrl_stereonav.config import AgentConfig, check_seeds
from torchrl_stereonav.statemap.triggers import SplitTrigger
from torchrl_stereonav.tabular.exploration import PaperExploration
from torchrl_stereonav.tabular.loss import QLambdaLoss, collector_policy
from torchrl_stereonav.tabular.q_table import TabularQ
from torchrl_stereonav.tabular.qlambda import WatkinsQLambda
from torchrl_stereonav.transforms.quantizer import HybridStateQuantizer

__all__ = ["TabularAgent", "make_exploration", "make_learner"]


def make_exploration(agent: AgentConfig, seeds: Sequence[int], runs: int | None) -> PaperExploration:
    """The paper's exploration rule of ``agent``: one stream (``runs`` None) or one per run."""
    if runs is None:
        return PaperExploration(greedy_prob=agent.greedy_prob, seed=seeds[0])
    return PaperExploration(greedy_prob=agent.greedy_prob, seeds=list(seeds))


def make_learner(agent: AgentConfig, q_module: torch.nn.Module) -> WatkinsQLambda:
    """Watkins Q(lambda) with ``agent``'s settings on a table or a network."""
    return WatkinsQLambda(q_module, alpha=agent.alpha, gamma=agent.gamma, lam=agent.lam, trace=agent.trace,
                          alpha_visits=agent.alpha_visits, lost_credit=agent.lost_credit)  # fmt: skip


class TabularAgent:
    """Everything the tabular learner owns, built from an :class:`~torchrl_stereonav.config.AgentConfig`.

    * ``quantizer``: the hybrid map, a :class:`~torchrl_stereonav.transforms.HybridStateQuantizer`
      (its ``.map``), to put in a ``TransformedEnv`` or behind a ``CellLookup``;
    * ``q``: the :class:`TabularQ` (capacity ``agent.max_cells``);
    * ``exploration``: :class:`PaperExploration`, one counter-based stream per run, keyed by
      its seed;
    * ``learner``: :class:`WatkinsQLambda` on the table;
    * ``trigger``: the :class:`~torchrl_stereonav.statemap.SplitTrigger`, whose splits the
      table and the learner follow.

    Nothing of it lives in the env. :class:`~torchrl_stereonav.training.OnlineTrainer`
    trains one (``trainer.tabular_agent``) through its own loop; :meth:`collector_policy`
    and :meth:`loss` train one from a TorchRL collector's batches instead.

    Args:
        agent: the settings (default: the paper's).

    Keyword Args:
        seeds: one seed per run (the exploration streams').
        runs: ``None`` (one run: envs of batch ``()`` or ``[B]``, one seed) or the number of
            runs R (envs of batch ``[R, B]``, R seeds).
        num_actions: the env's actions.
        image_width: the env's image width (the map's ``x_left`` range).

    Examples:
        >>> from torchrl.collectors import Collector
        >>> from torchrl_stereonav import StereoNavEnv
        >>> env = StereoNavEnv(batch_size=[2, 1], seed=[0, 1])
        >>> agent = TabularAgent(seeds=[0, 1], runs=2)
        >>> loss = agent.loss()
        >>> collector = Collector(env, agent.collector_policy(env), frames_per_batch=2 * 8, total_frames=2 * 24,
        ...                       auto_register_policy_transforms=False)
        >>> [int(loss(batch)["steps"]) for batch in collector]
        [14, 16, 16]
    """

    def __init__(self, agent: AgentConfig | None = None, *, seeds: Sequence[int] = (0,), runs: int | None = None,
                 num_actions: int = 5, image_width: int = 320) -> None:  # fmt: skip
        agent = agent if agent is not None else AgentConfig()
        if not isinstance(agent, AgentConfig):
            raise TypeError(f"agent must be an AgentConfig, got {type(agent).__name__}")
        seeds = check_seeds("seeds", tuple(seeds))
        if runs is not None and (isinstance(runs, bool) or not isinstance(runs, int) or runs < 1):
            raise ValueError(f"runs must be None or an int >= 1, got {runs!r}")
        if len(seeds) != (runs or 1):
            raise ValueError(f"seeds must hold one seed per run ({runs or 1}), got {len(seeds)}")
        self.config, self.seeds, self.runs = agent, seeds, runs
        self.quantizer = HybridStateQuantizer(agent.n_x, agent.n_d, runs=runs, max_cells=agent.max_cells,
                                              image_width=image_width, num_actions=num_actions)  # fmt: skip
        self.q = TabularQ(agent.max_cells, num_actions, runs=runs, forgive_clean=agent.forgive_clean,
                          forgive_untried=agent.forgive_untried)  # fmt: skip
        self.exploration = make_exploration(agent, seeds, runs)
        self.learner = make_learner(agent, self.q)
        self.trigger = SplitTrigger(
            self.quantizer.map, [self.q, self.learner], loop_window=agent.loop_window, split=agent.split,
            split_visits=agent.split_visits,
        )  # fmt: skip

    def collector_policy(self, env: EnvBase) -> TensorDictSequential:
        """The policy of a TorchRL collector of the bare ``env``, the map lookup first
        (:func:`~torchrl_stereonav.tabular.collector_policy`)."""
        return collector_policy(env, self.quantizer, self.q, self.exploration)

    def loss(self) -> QLambdaLoss:
        """A :class:`QLambdaLoss` of this agent's learner and trigger, for collector batches."""
        return QLambdaLoss(self.learner, trigger=self.trigger)

    def relookup(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``state_index`` of ``tensordict``'s ``physical_state`` in the current map
        (after a split of :func:`~torchrl_stereonav.tabular.loss.learn_step`)."""
        return tensordict.set("state_index", self.quantizer.lookup(tensordict.get("physical_state")))
