"""PPO for many seeds at once: TorchRL's ``ClipPPOLoss`` and ``GAE`` on stacked networks.

The actor (logits) and the critic are :class:`~torchrl_stereonav.neural.StackedMLP` of N
seeds, wrapped as TorchRL's ``ProbabilisticActor`` (a ``Categorical`` over the actions) and
``ValueOperator``, so TorchRL's ``GAE`` and ``ClipPPOLoss`` run on them unchanged, over
``[N, robots, steps]`` batches of one ``StereoNavEnv(batch_size=[N, robots])``. What keeps
the seeds apart:

- the loss is built with ``reduction="none"`` and each seed's rows are averaged alone, then
  the seeds' losses are summed (so each seed's slice of the stacked parameters gets the
  gradient it would get alone);
- advantages are normalised per seed (``normalize_advantage_exclude_dims=(0,)``);
- the actions are sampled, and each epoch's minibatches shuffled, from each seed's own
  streams (:data:`~torchrl_stereonav.core.rng.EXPLORATION_STREAM`,
  :data:`~torchrl_stereonav.core.rng.REPLAY_STREAM`); the gradient-norm clip is per seed.

Seed ``s`` in a batch therefore takes the actions and computes the losses it does alone, to
float rounding (tested).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Sequence

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_stereonav.config import check_real
from torchrl_stereonav.core.rng import EXPLORATION_STREAM, REPLAY_STREAM, stream_key
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig
from torchrl_stereonav.neural.dqn import clip_per_seed
from torchrl_stereonav.neural.stacked import StackedQValue
from torchrl_stereonav.neural.trainer import BUDGET, StackedTrainer, _to_cpu, check_learner, replace_fields

__all__ = ["PPOConfig", "PPOTrainer"]

CRITIC_INIT_STREAM = 4
"""The critic's initial weights come from ``stream_key(seed, CRITIC_INIT_STREAM)``: seeded by
the run's seed alone, and never the actor's draws (which come from the seed itself)."""


@dataclass(frozen=True)
class PPOConfig:
    """The PPO learner of N stacked seeds (each field is a command-line option, ``--ppo.*``).

    The defaults are the CleanRL / TorchRL PPO shape (64 robots, 32-step rollouts, 4 epochs of
    512-row minibatches, clip 0.2, entropy 0.01, GAE lambda 0.95, a gradient clip of 0.5) with
    the paper's gamma 0.9, a step size of 2e-3 and 131,072 steps a seed: chosen over seeds
    0-31 on the validation starts (seed 7), where they caught 100.0% (worst seed 99%) at
    1.24x the oracle's steps; at 3e-4 (CleanRL's) and 65,536 steps 99.4% (84%) at 2.11x,
    its policies stepping 6 inches only (docs/reproduction.md).

    Attributes:
        frames: environment steps per seed (all its robots together); ``--frames`` on the
            command line, the budget's name in every recipe.
        envs: robots per seed, stepped together.
        frames_per_batch: steps per seed between two rounds of updates (a multiple of ``envs``).
        epochs: passes over each batch.
        minibatch_size: rows per seed and update (it must divide ``frames_per_batch``).
        lr: Adam's step size.
        gamma: discount (the paper's 0.9 by default).
        lmbda: GAE's lambda.
        clip_epsilon: PPO's clip of the probability ratio.
        entropy_coeff: weight of the entropy bonus.
        critic_coeff: weight of the critic's (Huber) loss.
        max_grad_norm: per-seed gradient-norm clip; None clips nothing.
        hidden: hidden widths of the actor's and the critic's MLPs.
        activation: ``relu`` or ``tanh``.
        observation: ``features`` (x_left, d') or ``pixels`` (the env's ``pixel_block``
            images, read through their :class:`~torchrl_stereonav.neural.stacked.ColumnProfile`).
    """

    frames: Annotated[int, BUDGET] = 131_072
    envs: int = 64
    frames_per_batch: int = 2048
    epochs: int = 4
    minibatch_size: int = 512
    lr: float = 2e-3
    gamma: float = 0.9
    lmbda: float = 0.95
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.01
    critic_coeff: float = 0.5
    max_grad_norm: float | None = 0.5
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "relu"
    observation: str = "features"

    def __post_init__(self) -> None:
        check_learner(self, "epochs", "minibatch_size")
        if self.frames_per_batch % self.minibatch_size:
            raise ValueError(f"minibatch_size must divide frames_per_batch ({self.frames_per_batch}), "
                             f"got {self.minibatch_size}")  # fmt: skip
        check_real("lmbda", self.lmbda, 0.0, 1.0)
        check_real("clip_epsilon", self.clip_epsilon, 0.0, 1.0, open_low=True)
        check_real("entropy_coeff", self.entropy_coeff, 0.0, float("inf"))
        check_real("critic_coeff", self.critic_coeff, 0.0, float("inf"))

    replace = replace_fields


class PPOTrainer(StackedTrainer):
    """Trains N seeds' PPO as one program (module docstring) and keeps everything to resume.

    Args:
        env_config: the task.
        config: the learner.

    Keyword Args:
        seeds: the runs; seed ``s`` keys its env stream, action draws, minibatches and weights.
        device: where the env's outputs and the networks live.

    Examples:
        >>> trainer = PPOTrainer(StereoNavConfig(), PPOConfig(frames=256, envs=8, frames_per_batch=128,
        ...                                                   minibatch_size=64), seeds=[0, 1])
        >>> records = trainer.run()
        >>> int(records["frames"][-1]), trainer.updates, records["loss"].shape
        (256, 16, torch.Size([2, 2]))
    """

    config_class = PPOConfig
    streams = {"explore": EXPLORATION_STREAM, "replay": REPLAY_STREAM}
    stored_keys = ("observation", "action", "action_log_prob", ("next", "observation"), ("next", "reward"),
                   ("next", "terminated"), ("next", "truncated"), ("next", "done"))  # fmt: skip

    def __init__(self, env_config: StereoNavConfig, config: PPOConfig, *, seeds: Sequence[int],
                 device: torch.device | str = "cpu") -> None:  # fmt: skip
        super().__init__(env_config, config, seeds=seeds, device=device)
        actions = self.env_config.num_actions
        layers = dict(hidden=config.hidden, activation=config.activation)
        self.actor_net = self.network(actions, self.seeds, **layers)
        self.critic_net = self.network(1, [stream_key(seed, CRITIC_INIT_STREAM) for seed in self.seeds], **layers)
        key = self.observation_key
        logits = TensorDictModule(self.actor_net, in_keys=[key], out_keys=["logits"])
        self.actor = ProbabilisticActor(logits, in_keys=["logits"], distribution_class=torch.distributions.Categorical,
                                        return_log_prob=True)  # fmt: skip
        self.critic = ValueOperator(self.critic_net, in_keys=[key])
        self.advantage = GAE(gamma=config.gamma, lmbda=config.lmbda, value_network=self.critic, average_gae=False)
        self.loss = ClipPPOLoss(self.actor, self.critic, clip_epsilon=config.clip_epsilon,
                                entropy_coeff=config.entropy_coeff, critic_coeff=config.critic_coeff,
                                loss_critic_type="smooth_l1", normalize_advantage=True,
                                normalize_advantage_exclude_dims=(0,), reduction="none")  # fmt: skip
        self.parameters = [*self.actor_net.parameters(), *self.critic_net.parameters()]
        self.optimizer = torch.optim.Adam(self.parameters, lr=config.lr, fused=True)

    @torch.no_grad()
    def act(self, tensordict: TensorDict) -> TensorDict:
        """Actions ``[N, B]`` sampled from each seed's policy by its exploration stream (the
        inverse of the categorical's distribution function), with their log-probabilities."""
        log_probs = torch.log_softmax(self.actor_net(tensordict.get(self.observation_key)), dim=-1)
        draws = torch.from_numpy(self.draw("explore", log_probs.shape[1])).to(log_probs)
        cumulative = log_probs.exp().cumsum(-1)
        action = torch.searchsorted(cumulative, draws.unsqueeze(-1)).squeeze(-1).clamp_max(log_probs.shape[-1] - 1)
        tensordict.set("action", action)
        return tensordict.set("action_log_prob", log_probs.gather(-1, action.unsqueeze(-1)).squeeze(-1))

    def policy(self) -> StackedQValue:
        """The greedy module (the actor's logits as ``action_value``) of every seed, for tests."""
        return StackedQValue(self.actor_net, in_key=self.observation_key)

    def learn(self, chunk: TensorDict) -> torch.Tensor:
        """GAE on the batch, then ``epochs`` passes of per-seed shuffled minibatches."""
        cfg, n = self.config, self.num_seeds
        with torch.no_grad():
            self.advantage(chunk)
        rows = chunk.reshape(n, -1)  # [N, B * T]
        per_update = []
        for _ in range(cfg.epochs):
            order = torch.from_numpy(np.argsort(self.draw("replay", rows.shape[1]), axis=-1, kind="stable"))
            for start in range(0, rows.shape[1], cfg.minibatch_size):
                index = order[:, start : start + cfg.minibatch_size].to(self.device)
                minibatch = rows[self._seed_index.to(self.device).expand_as(index), index]
                terms = self.loss(minibatch)
                losses = sum(terms[key].reshape(n, -1).mean(-1) for key in ("loss_objective", "loss_critic",
                                                                            "loss_entropy"))  # fmt: skip
                self.optimizer.zero_grad(set_to_none=True)
                losses.sum().backward()
                if cfg.max_grad_norm is not None:
                    clip_per_seed(self.parameters, cfg.max_grad_norm)
                self.optimizer.step()
                self.updates += 1
                per_update.append(losses.detach())
        return torch.stack(per_update).mean(0)

    def _state(self) -> dict:
        return {
            "actor": {k: v.cpu() for k, v in self.actor_net.state_dict().items()},
            "critic": {k: v.cpu() for k, v in self.critic_net.state_dict().items()},
            "optimizer": _to_cpu(self.optimizer.state_dict()),
        }

    def _load_state(self, state: dict) -> None:
        self.actor_net.load_state_dict(state["actor"])
        self.critic_net.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
