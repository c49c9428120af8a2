"""The paper's action rule (section 2.3): epsilon-greedy that avoids negative actions."""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_stereonav.config import PAPER
from torchrl_stereonav.streams import RunStreams

__all__ = ["PaperExploration"]


class PaperExploration(TensorDictModuleBase):
    """Chooses actions from ``action_value`` by the paper's rule.

    * Actions with a negative value are avoided while any non-negative one exists.
    * Among the allowed actions, the best one is taken with probability
      ``greedy_prob`` (the paper's epsilon, 0.8); otherwise one of the other
      allowed actions, uniformly ("others share the remaining opportunities").
      With a single allowed action, that one.
    * When every value is negative the state is *ambiguous*: the action is
      uniformly random over all actions (``ambiguous="random"``, the paper's
      training rule) or the least bad one (``ambiguous="greedy"``, for tests
      with no exploration), and ``"ambiguous"`` is set so the state can be split.
    * Ties for the best value are broken uniformly at random.

    Randomness: one stream per run (:class:`~torchrl_stereonav.streams.RunStreams`).
    Built from ``seeds`` (one per run), the input's leading dimension is the run
    dimension (``[R, ..., num_actions]`` action values) and run ``r`` draws the
    same numbers whatever the other runs are; built from one ``generator``, there
    is one stream and the values may have any shape. Each call reads, per run,
    ``2 n A + n`` numbers (``n A`` with ``greedy_prob == 1``), ``n`` the run's
    rows: the tie-break scores, the scores among the other allowed actions, and
    the explore draws. A run none of whose rows will step (TorchRL's ``"_step"``
    entry all False for it) reads nothing, so runs that stand still keep their
    streams. Works on finite action values from a table or a network (a NaN has no rank). Writes
    ``"action"`` (int64) and ``"ambiguous"`` (bool).

    Under TorchRL's ``set_exploration_type`` with a deterministic type
    (``DETERMINISTIC``, ``MODE``, ``MEAN``) the rule is the test rule without
    randomness: the best allowed action, the least bad one in ambiguous states,
    ties to the lowest index, nothing drawn. ``RANDOM`` (what collectors set) or
    no type at all is the rule above. The module pickles (its streams travel as
    their state, e.g. to collector workers) and :meth:`set_seed` reseeds it.

    Keyword Args:
        greedy_prob: probability of the best allowed action, in ``[0, 1]``; 1.0 is
            the paper's test setting (no exploration).
        ambiguous: ``"random"`` or ``"greedy"``.
        generator: the random source of a single stream, or
        seeds: one seed per run, or
        streams: a ready :class:`RunStreams` (its runs are the leading dimension).

    Examples:
        >>> from tensordict import TensorDict
        >>> rule = PaperExploration(greedy_prob=1.0, ambiguous="greedy",
        ...                         generator=torch.Generator().manual_seed(0))
        >>> values = torch.tensor([[-1.0, 2.0, 0.0, 5.0, -3.0], [-1.0, -2.0, -1.5, -4.0, -5.0]])
        >>> out = rule(TensorDict({"action_value": values}, [2]))
        >>> out["action"].tolist(), out["ambiguous"].tolist()
        ([3, 0], [False, True])
    """

    def __init__(
        self,
        *,
        greedy_prob: float = PAPER.greedy_prob,
        ambiguous: str = "random",
        generator: torch.Generator | None = None,
        seeds: Sequence[int] | None = None,
        streams: RunStreams | None = None,
        in_key: str = "action_value",
    ) -> None:
        super().__init__()
        if isinstance(greedy_prob, bool) or not isinstance(greedy_prob, (int, float)) or not 0.0 <= greedy_prob <= 1.0:
            raise ValueError(f"greedy_prob must lie in [0, 1], got {greedy_prob!r}")
        if ambiguous not in ("random", "greedy"):
            raise ValueError(f"ambiguous must be 'random' or 'greedy', got {ambiguous!r}")
        if sum(x is not None for x in (generator, seeds, streams)) > 1:
            raise ValueError("give at most one of generator, seeds and streams")
        self.greedy_prob, self.ambiguous = float(greedy_prob), ambiguous
        if streams is not None:
            self.runs = streams.runs
        elif seeds is not None:
            streams = RunStreams(seeds=seeds)
            self.runs = streams.runs
        else:
            streams = RunStreams([generator if generator is not None else torch.Generator()])
            self.runs = None
        self.streams = streams
        self.in_keys, self.out_keys = [in_key], ["action", "ambiguous"]

    def set_seed(self, seed: int | Sequence[int]) -> None:
        """Reseeds the streams: an int for one stream (or ``seed + r`` for run ``r``), or one
        int per run. Collector workers holding copies of the policy can each take their own."""
        seeds = [seed + r for r in range(self.streams.runs)] if isinstance(seed, int) else list(seed)
        self.streams.reseed(seeds)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        values = tensordict.get(self.in_keys[0])
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return self._deterministic(tensordict, values)
        runs = self.runs if self.runs is not None else 1
        if self.runs is not None and (values.dim() < 2 or values.shape[0] != self.runs):
            raise ValueError(
                f"a rule of {self.runs} runs takes {self.in_keys[0]} with a leading dimension of "
                f"{self.runs}, got shape {tuple(values.shape)}"
            )
        batched = values.reshape(runs, -1, values.shape[-1])  # [R, n, A]
        n, num_actions = batched.shape[1:]
        stepping = tensordict.get("_step", None)
        active = None if stepping is None else stepping.reshape(runs, -1).any(-1)
        explore = self.greedy_prob < 1.0
        draws = self.streams.uniform(n * (2 * num_actions + 1) if explore else n * num_actions, active)
        draws = draws.to(values.device)
        allowed = batched >= 0
        ambiguous = ~allowed.any(dim=-1)
        allowed = allowed | ambiguous.unsqueeze(-1)
        # The best value is the best allowed one: >= 0 while any action is allowed, and
        # every action is allowed when none is.
        tied = batched == batched.amax(dim=-1, keepdim=True)
        # One draw per action: the largest score among the candidates picks it.
        scores = draws[:, : n * num_actions].view(runs, n, num_actions)
        greedy = _pick(scores, tied)
        action = greedy
        if explore:
            others = allowed.clone()
            others.scatter_(-1, greedy.unsqueeze(-1), False)
            # Fresh scores: reusing the tie-break draws would bias this choice.
            other_scores = draws[:, n * num_actions : 2 * n * num_actions].view(runs, n, num_actions)
            other = _pick(other_scores, others)
            chance = draws[:, 2 * n * num_actions :]
            action = torch.where((chance >= self.greedy_prob) & others.any(dim=-1), other, greedy)
        if self.ambiguous == "random":
            action = torch.where(ambiguous, _first_max(scores), action)
        shape = values.shape[:-1]
        tensordict.set("action", action.reshape(shape))
        tensordict.set("ambiguous", ambiguous.reshape(shape))
        return tensordict

    def _deterministic(self, tensordict: TensorDictBase, values: torch.Tensor) -> TensorDictBase:
        """TorchRL's deterministic exploration type (``MODE``, ``MEAN``, ``DETERMINISTIC``):
        the best allowed action, the least bad one in ambiguous states, ties to the lowest
        index; no random numbers are read."""
        ambiguous = ~(values >= 0).any(dim=-1)
        # The best allowed action is the best action (see forward), the first on a tie.
        tensordict.set("action", _first_max(values))
        tensordict.set("ambiguous", ambiguous)
        return tensordict


def _first_max(values: torch.Tensor) -> torch.Tensor:
    """``values.argmax(-1)``, the first index on a tie, as ``max``'s indices: the same
    numbers, 3x faster over the 5 actions of 4096 rows on CPU."""
    return values.max(dim=-1).indices


def _pick(scores: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """The candidate with the largest score, the first on a tie; with no candidate, 0.

    Scores lie in [0, 1): this is ``torch.where(candidates, scores, -1.0).argmax(-1)``,
    the same numbers from arithmetic (``s * 1 - 0 = s``, ``s * 0 - 1 = -1``), as
    ``torch.where`` branches per element and runs 3-4x slower on random masks.
    """
    return _first_max(scores * candidates - (~candidates).to(scores.dtype))
