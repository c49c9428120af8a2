"""Watkins' Q(lambda) on networks for many seeds at once: the paper's learner with an MLP in
place of the table.

Each step of every robot is one pass of the paper's Figure 2, with one eligibility trace per
parameter and robot (semi-gradient Watkins Q(lambda), Sutton and Barto 2018, section 12.10)::

    a' = the paper's rule at s' (PaperExploration: greedy 0.8, negative actions avoided)
    delta = r + gamma max_b Q(s', b) - Q(s, a)          (no bootstrap when s' is terminal)
    e = e + grad Q(s, a)
    theta = theta + alpha * mean over the seed's robots of delta e
    e = gamma lambda e  if a' is greedy and the episode goes on, else e = 0

- The N seeds' networks are one :class:`~torchrl_stereonav.neural.StackedMLP`; the per-robot
  gradients come from :meth:`~torchrl_stereonav.neural.StackedMLP.row_gradients` (one
  backward for all rows), the traces are ``[N, robots, *parameter]`` tensors.
- The robots of a seed average their updates, as the table's robots do on a shared entry, so
  ``alpha`` is the step of one robot-step whatever the number of robots.
- ``lost_credit="pair"`` (as the ``best`` presets): a step that loses the target is undone,
  so its TD error updates along its own gradient alone and leaves the traces as they were;
  ``"traces"`` is the paper's Figure 2.
- ``optimizer="adam"``: the update direction ``mean(delta e)`` is handed to a fused Adam as
  the (negated) gradient, which gives each parameter its own step size (the per-pair step
  size a table gets from visit counts); ``"sgd"`` is the update above.

Every random number of seed ``s`` comes from its own streams (the env's, the rule's
exploration stream, its initial weights), so seed ``s`` in a batch takes the actions and
computes the TD errors it does alone, to float rounding (tested).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Sequence

import torch
from tensordict import TensorDict

from torchrl_stereonav._checks import check_tensor
from torchrl_stereonav.config import LOST_CREDITS, check_choice, check_real
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig
from torchrl_stereonav.neural.stacked import ProfileMLP, StackedQValue
from torchrl_stereonav.neural.trainer import BUDGET, StackedTrainer, _to_cpu, check_learner, replace_fields
from torchrl_stereonav.tabular.exploration import PaperExploration

__all__ = ["OPTIMIZERS", "QLambdaConfig", "QLambdaTrainer"]

OPTIMIZERS = ("adam", "sgd")


@dataclass(frozen=True)
class QLambdaConfig:
    """Watkins Q(lambda) on N stacked networks (each field is a command-line option, ``--qlambda.*``).

    The defaults (Adam at 2e-3 annealed to 0 over 88,064 steps a seed, 8 robots, the lost
    step's own credit, a 2-64-64-5 ReLU MLP; the paper's gamma, lambda and greedy
    probability) were chosen over seeds on the validation starts (seed 7):
    ``experiments/qlambda_network_variants.py`` and docs/reproduction.md. The paper's
    Figure 2 on a network is ``optimizer="sgd", lost_credit="traces", anneal=False``.

    Attributes:
        frames: environment steps per seed (all its robots together); ``--frames`` on the
            command line, the budget's name in every recipe.
        envs: robots per seed, stepped together; each has its own traces.
        alpha: step size (of Adam, or of the plain update).
        gamma: discount (paper: 0.9).
        lam: trace decay (paper: 0.8).
        greedy_prob: probability of the best allowed action (paper: 0.8).
        lost_credit: ``"traces"`` (the paper) or ``"pair"`` (module docstring).
        optimizer: ``"adam"`` or ``"sgd"`` (module docstring).
        anneal: the step size falls linearly from ``alpha`` to 0 over ``frames``.
        hidden: the MLP's hidden widths.
        activation: ``relu`` or ``tanh``.
        observation: ``features`` (x_left, d') or ``pixels`` (the env's ``pixel_block``
            images, read through their :class:`~torchrl_stereonav.neural.stacked.ColumnProfile`).
    """

    frames: Annotated[int, BUDGET] = 88_064
    envs: int = 8
    alpha: float = 2e-3
    gamma: float = 0.9
    lam: float = 0.8
    greedy_prob: float = 0.8
    lost_credit: str = "pair"
    optimizer: str = "adam"
    anneal: bool = True
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "relu"
    observation: str = "features"

    @property
    def frames_per_batch(self) -> int:
        """One step of every robot: the learner is online."""
        return self.envs

    def __post_init__(self) -> None:
        check_learner(self)
        check_real("alpha", self.alpha, 0.0, 1.0, open_low=True)
        check_real("lam", self.lam, 0.0, 1.0)
        check_real("greedy_prob", self.greedy_prob, 0.0, 1.0)
        check_choice("lost_credit", self.lost_credit, LOST_CREDITS)
        check_choice("optimizer", self.optimizer, OPTIMIZERS)
        if not isinstance(self.anneal, bool):
            raise ValueError(f"anneal must be a bool, got {self.anneal!r}")

    replace = replace_fields


class QLambdaTrainer(StackedTrainer):
    """Trains N seeds' Watkins Q(lambda) networks as one program (module docstring) and keeps
    everything to resume.

    Args:
        env_config: the task (its rewards scaled to a catch +1).
        config: the learner.

    Keyword Args:
        seeds: the runs; seed ``s`` keys its env stream, exploration and weights.
        device: where the env's outputs, the networks and the traces live.

    Examples:
        >>> trainer = QLambdaTrainer(StereoNavConfig(), QLambdaConfig(frames=64, envs=4, hidden=(8,)), seeds=[0, 1])
        >>> records = trainer.run()
        >>> int(records["frames"][-1]), trainer.updates, records["loss"].shape
        (64, 16, torch.Size([16, 2]))
    """

    config_class = QLambdaConfig
    stored_keys = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "terminated"),
                   ("next", "done"), ("next", "lost"))  # fmt: skip

    def __init__(self, env_config: StereoNavConfig, config: QLambdaConfig, *, seeds: Sequence[int],
                 device: torch.device | str = "cpu") -> None:  # fmt: skip
        super().__init__(env_config, config, seeds=seeds, device=device)
        self.net = self.network(self.env_config.num_actions, self.seeds, hidden=config.hidden,
                                activation=config.activation)  # fmt: skip
        self.mlp = self.net.mlp if isinstance(self.net, ProfileMLP) else self.net
        self.parameters = list(self.mlp.parameters())
        self.rule = PaperExploration(greedy_prob=config.greedy_prob, ambiguous="random", seeds=list(self.seeds))
        self.traces = [torch.zeros(self.num_seeds, config.envs, *p.shape[1:], device=self.device)
                       for p in self.parameters]  # fmt: skip
        self.optimizer = torch.optim.Adam(self.parameters, lr=config.alpha, fused=True) \
            if config.optimizer == "adam" else None  # fmt: skip
        self._next_action: torch.Tensor | None = None

    def _inputs(self, observation: torch.Tensor) -> torch.Tensor:
        return self.net.profile(observation) if isinstance(self.net, ProfileMLP) else observation

    def _choose(self, values: torch.Tensor) -> torch.Tensor:
        return self.rule(TensorDict({"action_value": values.cpu()}, values.shape[:-1]))["action"].to(self.device)

    @torch.no_grad()
    def act(self, tensordict: TensorDict) -> TensorDict:
        """The paper's rule at the step's state: the action :meth:`learn` chose there (Watkins
        chooses ``a'`` before the update), or, at the first step, one chosen now."""
        action = self._next_action
        if action is None:
            action = self._choose(self.net(tensordict.get(self.observation_key)))
        self._next_action = None
        return tensordict.set("action", action)

    def policy(self) -> StackedQValue:
        """The Q module (``observation`` -> ``action_value``) of every seed, for the tests."""
        return StackedQValue(self.net, in_key=self.observation_key)

    @torch.no_grad()
    def learn(self, chunk: TensorDict) -> torch.Tensor:
        """One Figure-2 pass for every robot of the ``[N, B, 1]`` step; returns each seed's
        mean squared TD error ``[N]``."""
        cfg = self.config
        step = chunk[..., 0]
        key = self.observation_key
        nxt = step.get("next")
        action = step.get("action")
        values, grads = self.mlp.row_gradients(self._inputs(step.get(key)), action)
        value = values.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        best = self.net(nxt.get(key)).amax(-1)
        terminated = nxt.get("terminated").squeeze(-1)
        done = nxt.get("done").squeeze(-1)
        delta = nxt.get("reward").squeeze(-1) + cfg.gamma * best * ~terminated - value  # [N, B]
        # a' at the state the robots act in next (the reset state after an episode's end),
        # with the values before this update.
        following = self.net(self._pending.get(key))
        next_action = self._choose(following)
        greedy = following.gather(-1, next_action.unsqueeze(-1)).squeeze(-1) == following.amax(-1)
        pair = nxt.get("lost").squeeze(-1) & (cfg.lost_credit == "pair")
        keep_trace = (~pair).to(delta.dtype)
        decay = torch.where(pair, 1.0, torch.where(greedy & ~done, cfg.gamma * cfg.lam, 0.0))
        weight = delta / delta.shape[1]  # the mean over the seed's robots
        directions = []
        for trace, grad in zip(self.traces, grads):
            shape = (*delta.shape, *([1] * (grad.dim() - 2)))
            trace.add_(grad * keep_trace.view(shape))
            along = torch.where(pair.view(shape), grad, trace)
            directions.append(torch.einsum("nb,nb...->n...", weight, along))
            trace.mul_(decay.view(shape))
        alpha = self.annealed(cfg.alpha) if cfg.anneal else cfg.alpha
        if self.optimizer is None:
            torch._foreach_add_(self.parameters, directions, alpha=alpha)
        else:
            self.optimizer.param_groups[0]["lr"] = alpha
            for parameter, direction in zip(self.parameters, directions):
                parameter.grad = direction.neg_()
            self.optimizer.step()
        self._next_action = next_action
        self.updates += 1
        return delta.square().mean(-1)

    # ------------------------------------------------------------------ checkpoints
    def _state(self) -> dict:
        return {
            "net": {k: v.cpu() for k, v in self.mlp.state_dict().items()},
            "traces": [t.cpu() for t in self.traces],
            "rule": {k: v.clone() for k, v in self.rule.state_dict().items()},
            "optimizer": _to_cpu(self.optimizer.state_dict()) if self.optimizer is not None else None,
            "next_action": None if self._next_action is None else self._next_action.cpu(),
        }

    def _load_state(self, state: dict) -> None:
        where = type(self).__name__  # (everything checked before anything changes)
        traces = state.get("traces")
        if not isinstance(traces, list) or len(traces) != len(self.traces):
            raise ValueError(f"corrupted or mismatched checkpoint: {where} 'traces' must be a list of "
                             f"{len(self.traces)} tensors")  # fmt: skip
        for k, (saved, mine) in enumerate(zip(traces, self.traces)):
            check_tensor(where, f"traces[{k}]", saved, dtype=mine.dtype, shape=list(mine.shape), finite=True)
        if state.get("next_action") is not None:
            check_tensor(where, "next_action", state["next_action"], dtype=torch.int64,
                         shape=[self.num_seeds, self.config.envs], low=0, high=self.env_config.num_actions - 1)  # fmt: skip
        self.mlp.load_state_dict(state["net"])
        for trace, saved in zip(self.traces, traces):
            trace.copy_(saved)
        self.rule.load_state_dict(state["rule"])
        if self.optimizer is not None:
            self.optimizer.load_state_dict(state["optimizer"])
        self._next_action = None if state["next_action"] is None else state["next_action"].to(self.device)
