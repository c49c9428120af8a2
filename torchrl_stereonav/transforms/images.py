"""Image downsampling that needs no torchvision (TorchRL's Resize does)."""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.transforms import ObservationTransform

__all__ = ["DownsampleImage"]


class DownsampleImage(ObservationTransform):
    """Averages ``factor x factor`` pixel blocks of float images ``[..., C, H, W]``.

    Put it after :class:`~torchrl.envs.transforms.ToTensorImage`. ``H`` and ``W``
    must be multiples of ``factor`` (240 x 320 with 4 gives 60 x 80).

    Args:
        factor: block size, an int >= 1.
        in_keys: image entries (default: both stereo images).

    Examples:
        >>> from tensordict import TensorDict
        >>> image = torch.arange(16.0).reshape(1, 4, 4)
        >>> DownsampleImage(2, in_keys=["pixels"])(TensorDict({"pixels": image}, []))["pixels"]
        tensor([[[ 2.5000,  4.5000],
                 [10.5000, 12.5000]]])
    """

    def __init__(self, factor: int, in_keys: Sequence[str] = ("pixels_left", "pixels_right")) -> None:
        if isinstance(factor, bool) or not isinstance(factor, int) or factor < 1:
            raise ValueError(f"factor must be an int >= 1, got {factor!r}")
        super().__init__(in_keys=list(in_keys), out_keys=list(in_keys))
        self.factor = factor

    def _apply_transform(self, image: torch.Tensor) -> torch.Tensor:
        if not image.is_floating_point():
            raise TypeError(f"DownsampleImage needs float images (use ToTensorImage first), got {image.dtype}")
        height, width = image.shape[-2:]
        if height % self.factor or width % self.factor:
            raise ValueError(f"image size {height} x {width} is not a multiple of factor={self.factor}")
        flat = image.reshape(-1, *image.shape[-3:])
        pooled = torch.nn.functional.avg_pool2d(flat, self.factor)
        return pooled.reshape(*image.shape[:-2], *pooled.shape[-2:])

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key in self.in_keys:
            spec = observation_spec[key]
            shape = (*spec.shape[:-2], spec.shape[-2] // self.factor, spec.shape[-1] // self.factor)
            if isinstance(spec, Bounded):  # block means stay within the same bounds
                low, high = spec.space.low.min().item(), spec.space.high.max().item()
                observation_spec[key] = Bounded(low, high, shape=shape, dtype=spec.dtype, device=spec.device)
            else:
                observation_spec[key] = Unbounded(shape=shape, dtype=spec.dtype, device=spec.device)
        return observation_spec
