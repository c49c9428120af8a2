"""The paper's action rule (section 2.3): epsilon-greedy that avoids negative actions."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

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

    All draws come from ``generator`` (pass the env's, ``env.generator``, for one
    seed to fix a whole run). Works on any ``[..., num_actions]`` action values,
    from a table or a network. Writes ``"action"`` (int64) and ``"ambiguous"`` (bool).

    Keyword Args:
        greedy_prob: probability of the best allowed action, in ``[0, 1]``; 1.0 is
            the paper's test setting (no exploration).
        ambiguous: ``"random"`` or ``"greedy"``.
        generator: the random source.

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
        greedy_prob: float = 0.8,
        ambiguous: str = "random",
        generator: torch.Generator | None = None,
        in_key: str = "action_value",
    ) -> None:
        super().__init__()
        if not isinstance(greedy_prob, (int, float)) or not 0.0 <= greedy_prob <= 1.0:
            raise ValueError(f"greedy_prob must lie in [0, 1], got {greedy_prob!r}")
        if ambiguous not in ("random", "greedy"):
            raise ValueError(f"ambiguous must be 'random' or 'greedy', got {ambiguous!r}")
        self.greedy_prob, self.ambiguous = float(greedy_prob), ambiguous
        self.generator = generator if generator is not None else torch.Generator()
        self.in_keys, self.out_keys = [in_key], ["action", "ambiguous"]

    def _uniform(self, shape: torch.Size, device: torch.device) -> torch.Tensor:
        gen = self.generator
        return torch.rand(shape, generator=gen, device=gen.device).to(device)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        values = tensordict.get(self.in_keys[0])
        allowed = values >= 0
        ambiguous = ~allowed.any(dim=-1)
        allowed = allowed | ambiguous.unsqueeze(-1)
        masked = torch.where(allowed, values, -torch.inf)
        tied = masked == masked.amax(dim=-1, keepdim=True)
        # One draw per action: the largest score among the candidates picks it.
        scores = self._uniform(values.shape, values.device)
        greedy = torch.where(tied, scores, -1.0).argmax(dim=-1)
        action = greedy
        if self.greedy_prob < 1.0:
            others = allowed.clone()
            others.scatter_(-1, greedy.unsqueeze(-1), False)
            # Fresh scores: reusing the tie-break draws would bias this choice.
            other_scores = self._uniform(values.shape, values.device)
            other = torch.where(others, other_scores, -1.0).argmax(dim=-1)
            explore = (self._uniform(values.shape[:-1], values.device) >= self.greedy_prob)
            action = torch.where(explore & others.any(dim=-1), other, greedy)
        if self.ambiguous == "random":
            anything = torch.where(ambiguous, scores.argmax(dim=-1), action)
            action = anything
        tensordict.set("action", action)
        tensordict.set("ambiguous", ambiguous)
        return tensordict
