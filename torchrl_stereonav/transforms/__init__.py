"""Observation transforms: the hybrid state map, the vision path, width equivalence."""

from torchrl_stereonav.transforms.detector import TargetDetector
from torchrl_stereonav.transforms.equivalence import WidthEquivalence
from torchrl_stereonav.transforms.images import DownsampleImage
from torchrl_stereonav.transforms.quantizer import HybridStateQuantizer, SplitResult, log_edges, uniform_edges

__all__ = [
    "DownsampleImage",
    "HybridStateQuantizer",
    "SplitResult",
    "TargetDetector",
    "WidthEquivalence",
    "log_edges",
    "uniform_edges",
]
