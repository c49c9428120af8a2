"""The paper's action rule (section 2.3): epsilon-greedy that avoids negative actions."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_stereonav.config import PAPER
from torchrl_stereonav.core import as_array
from torchrl_stereonav.core import tabular as kernels
from torchrl_stereonav.core.arrays import ExploreArrays
from torchrl_stereonav.core.rng import EXPLORATION_STREAM, stream_keys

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

    The rule is the kernel :func:`torchrl_stereonav.core.tabular.choose`; this module
    is its TorchRL adapter (values are read on the CPU, the actions written back on
    the values' device).

    Randomness: one counter-based stream per run (:mod:`torchrl_stereonav.core.rng`).
    Built from ``seeds`` (one per run), the input's leading dimension is the run
    dimension (``[R, ..., num_actions]`` action values) and run ``r`` draws the
    same numbers whatever the other runs are; built from one ``seed`` (or a seed drawn
    from ``generator``), there is one stream and the values may have any shape. Each
    decision takes 3 numbers of its run's stream, rows in order. A run none of whose
    rows will step (TorchRL's ``"_step"`` entry all False for it) reads nothing, so
    runs that stand still keep their streams. Works on finite action values from a
    table or a network (a NaN has no rank). Writes ``"action"`` (int64) and
    ``"ambiguous"`` (bool). The stream counters are buffers (``counters``), so the
    module's ``state_dict`` saves its place in the streams, and it pickles and
    deep-copies (e.g. to collector workers).

    Under TorchRL's ``set_exploration_type`` with a deterministic type
    (``DETERMINISTIC``, ``MODE``, ``MEAN``) the rule is the test rule without
    randomness: the best allowed action, the least bad one in ambiguous states,
    ties to the lowest index, nothing drawn. ``RANDOM`` (what collectors set) or
    no type at all is the rule above. :meth:`set_seed` reseeds it.

    Keyword Args:
        greedy_prob: probability of the best allowed action, in ``[0, 1]``; 1.0 is
            the paper's test setting (no exploration).
        ambiguous: ``"random"`` or ``"greedy"``.
        seed: the seed of a single stream (an int), or
        generator: a ``torch.Generator`` to draw that seed from, or
        seeds: one seed per run. None of them: a seed is drawn at random.
        stream: the stream's purpose (:data:`~torchrl_stereonav.core.rng.EXPLORATION_STREAM`;
            the greedy tests use another), so that the runs' streams for different
            purposes are independent.

    Examples:
        >>> from tensordict import TensorDict
        >>> rule = PaperExploration(greedy_prob=1.0, ambiguous="greedy", seed=0)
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
        seed: int | None = None,
        generator: torch.Generator | None = None,
        seeds: Sequence[int] | None = None,
        stream: int = EXPLORATION_STREAM,
        in_key: str = "action_value",
    ) -> None:
        super().__init__()
        if isinstance(greedy_prob, bool) or not isinstance(greedy_prob, (int, float)) or not 0.0 <= greedy_prob <= 1.0:
            raise ValueError(f"greedy_prob must lie in [0, 1], got {greedy_prob!r}")
        if ambiguous not in ("random", "greedy"):
            raise ValueError(f"ambiguous must be 'random' or 'greedy', got {ambiguous!r}")
        if sum(x is not None for x in (seed, generator, seeds)) > 1:
            raise ValueError("give at most one of seed, generator and seeds")
        if generator is not None:
            if not isinstance(generator, torch.Generator):
                raise TypeError(f"generator must be a torch.Generator, got {type(generator).__name__}")
            seed = int(torch.randint(0, 2**62, (), generator=generator))
        if seeds is not None:
            seeds = list(seeds)
            self.runs = len(seeds)
        else:
            seeds = [seed if seed is not None else int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)]
            self.runs = None
        self.greedy_prob, self.ambiguous, self.stream = float(greedy_prob), ambiguous, stream
        self.register_buffer("keys", torch.zeros(len(seeds), dtype=torch.int64))  # uint64 keys, as int64 bits
        self.register_buffer("counters", torch.zeros(len(seeds), dtype=torch.int64))
        self.set_seed(seeds)
        self.in_keys = [in_key]
        self.out_keys = ["action", "ambiguous"]

    def set_seed(self, seed: int | Sequence[int]) -> None:
        """Reseeds the streams: an int for one stream (or ``seed + r`` for run ``r``), or one
        int per run. Collector workers holding copies of the policy can each take their own."""
        count = self.keys.shape[0]
        seeds = [seed + r for r in range(count)] if isinstance(seed, int) else list(seed)
        if len(seeds) != count or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
            raise ValueError(f"seeds must be {count} ints >= 0 (one per run), got {seed!r}")
        self.keys.copy_(torch.from_numpy(stream_keys(seeds, self.stream).view(np.int64)))
        self.counters.zero_()

    def arrays(self) -> ExploreArrays:
        """The kernels' :class:`~torchrl_stereonav.core.arrays.ExploreArrays`: each run's
        stream key (uint64) and counter, and ``greedy_prob``."""
        return ExploreArrays(self.keys.numpy().view(np.uint64), self.counters.numpy(), self.greedy_prob)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        values = tensordict.get(self.in_keys[0])
        runs = self.runs if self.runs is not None else 1
        if self.runs is not None and (values.dim() < 2 or values.shape[0] != self.runs):
            raise ValueError(
                f"a rule of {self.runs} runs takes {self.in_keys[0]} with a leading dimension of "
                f"{self.runs}, got shape {tuple(values.shape)}"
            )
        flat = as_array(values, np.float64, -1, values.shape[-1])
        stepping = tensordict.get("_step", None)
        active = np.ones(runs, dtype=np.bool_) if stepping is None else \
            as_array(stepping, np.bool_, runs, -1).any(-1)  # fmt: skip
        deterministic = exploration_type() not in (ExplorationType.RANDOM, None)
        action, ambiguous = kernels.choose_rows(
            flat, self.keys.numpy().view(np.uint64), self.counters.numpy(), max(flat.shape[0] // runs, 1), active,
            self.greedy_prob, self.ambiguous == "random", deterministic,
        )  # fmt: skip
        shape = values.shape[:-1]
        tensordict.set("action", torch.from_numpy(action).reshape(shape).to(values.device))
        tensordict.set("ambiguous", torch.from_numpy(ambiguous).reshape(shape).to(values.device))
        return tensordict
