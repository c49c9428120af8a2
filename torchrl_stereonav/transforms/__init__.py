"""Observation transforms: the hybrid state map, the vision path, width equivalence."""

from torchrl_stereonav.transforms.detector import TargetDetector
from torchrl_stereonav.transforms.equivalence import WidthEquivalence
from torchrl_stereonav.transforms.images import DownsampleImage
from torchrl_stereonav.transforms.quantizer import (
    CellLookup, HybridStateQuantizer, SplitResult, StateIndexRelookup, log_edges, uniform_edges,
)  # fmt: skip

__all__ = [
    "CellLookup",
    "DownsampleImage",
    "HybridStateQuantizer",
    "SplitResult",
    "StateIndexRelookup",
    "TargetDetector",
    "WidthEquivalence",
    "log_edges",
    "uniform_edges",
]
