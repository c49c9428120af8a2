"""The hybrid state map (section 2.3) as its own package.

* :mod:`~torchrl_stereonav.statemap.edges`: the static cut (uniform ``x_left``, logarithmic ``d'``).
* :class:`HybridStateMap`: the partition of the physical grid into cells, the lookup,
  and the fail/succeed experience lists; one map per run.
* :func:`cut_box`: the splitter, where to cut a cell.
* :class:`SplitTrigger`: when to split (ambiguous states, action loops:
  :func:`alternating_turns`).
* :class:`SplitResult` / :class:`SplitFollower`: the one protocol by which the Q table
  and the learner follow splits.

The TorchRL transform :class:`~torchrl_stereonav.transforms.HybridStateQuantizer`
is a thin adapter over :class:`HybridStateMap`.
"""

from torchrl_stereonav.statemap.edges import log_edges, uniform_edges
from torchrl_stereonav.statemap.map import HybridStateMap
from torchrl_stereonav.statemap.protocol import MapFullError, SplitFollower, SplitResult
from torchrl_stereonav.statemap.splitter import cut_box
from torchrl_stereonav.statemap.triggers import SplitTrigger, alternating_turns

__all__ = [
    "HybridStateMap",
    "MapFullError",
    "SplitFollower",
    "SplitResult",
    "SplitTrigger",
    "alternating_turns",
    "cut_box",
    "log_edges",
    "uniform_edges",
]
