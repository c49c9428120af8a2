"""The vision path: target columns measured from the stereo images."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite
from torchrl.envs.transforms import Transform

__all__ = ["TargetDetector"]


class TargetDetector(Transform):
    """Measures ``x_left`` / ``x_right`` from ``pixels_left`` / ``pixels_right``.

    The paper's robot has "a build-in object detection and tracking algorithm";
    on the simulator's plain background a threshold is that algorithm: a pixel
    belongs to the target when its first channel is at most ``threshold``
    (dark target on a light background; ``dark_target=False`` flips it).
    ``x_left`` is the left-most target column of the left image, ``x_right`` the
    right-most target column of the right image; the transform also writes
    ``pseudo_disparity`` and ``physical_state`` from them, overwriting any
    analytic values, so everything downstream runs from pixels. On clean
    renders the values equal the env's analytic ones exactly.

    Not found: where an image holds no target pixel, ``x_left`` and ``x_right``
    are both -1, ``pseudo_disparity`` 0, and ``target_found`` is False (the env
    never produces this: a lost target is undone; only a rendering of an empty
    scene does).

    Works batched on any device: images ``[..., H, W, C]`` uint8.

    Keyword Args:
        threshold: grey level separating target and background (default 100,
            between the env's defaults of 0 and 200).
        dark_target: the target is darker than the background.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_stereonav import StereoNavEnv
        >>> env = TransformedEnv(StereoNavEnv(seed=0, from_pixels=True), TargetDetector())
        >>> td = env.reset()
        >>> td["x_left"].item(), td["x_right"].item(), bool(td["target_found"])
        (95, 88, True)
        >>> td["physical_state"].tolist()          # the same columns as the analytic ones
        [95, 7]
    """

    def __init__(self, *, threshold: int = 100, dark_target: bool = True) -> None:
        if isinstance(threshold, bool) or not isinstance(threshold, int) or not 0 <= threshold <= 255:
            raise ValueError(f"threshold must be an int grey level in [0, 255], got {threshold!r}")
        super().__init__(
            in_keys=["pixels_left", "pixels_right"],
            out_keys=["x_left", "x_right", "pseudo_disparity", "physical_state", "target_found"],
        )
        self.threshold = threshold
        self.dark_target = dark_target

    def measure(
        self, left: torch.Tensor, right: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(x_left, x_right, found)`` for ``[..., H, W, C]`` image pairs."""
        for name, image in (("pixels_left", left), ("pixels_right", right)):
            if image.dtype != torch.uint8 or image.dim() < 3:
                raise TypeError(f"{name} must be uint8 images [..., H, W, C], got {image.dtype} "
                                f"{tuple(image.shape)}")  # fmt: skip
        width = left.shape[-2]
        columns = torch.arange(width, device=left.device)
        hits = []
        for image in (left, right):
            plane = image[..., 0]
            target = plane <= self.threshold if self.dark_target else plane > self.threshold
            hits.append(target.any(dim=-2))  # [..., W]
        hit_left, hit_right = hits
        x_left = torch.where(hit_left, columns, width).amin(dim=-1)
        x_right = torch.where(hit_right, columns, -1).amax(dim=-1)
        found = hit_left.any(dim=-1) & hit_right.any(dim=-1)
        x_left = torch.where(found, x_left, -1)
        x_right = torch.where(found, x_right, -1)
        return x_left, x_right, found

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        x_left, x_right, found = self.measure(
            next_tensordict.get("pixels_left"), next_tensordict.get("pixels_right")
        )
        pseudo_disparity = x_left - x_right
        next_tensordict.set("x_left", x_left)
        next_tensordict.set("x_right", x_right)
        next_tensordict.set("pseudo_disparity", pseudo_disparity)
        next_tensordict.set("physical_state", torch.stack((x_left, pseudo_disparity), dim=-1))
        next_tensordict.set("target_found", found)
        return next_tensordict

    forward = _call

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        image = observation_spec["pixels_left"]
        shape, device = image.shape[:-3], image.device
        width = image.shape[-2]
        column = Bounded(-1, width - 1, shape=shape, dtype=torch.int64, device=device)
        observation_spec["x_left"] = column
        observation_spec["x_right"] = column.clone()
        observation_spec["pseudo_disparity"] = Bounded(
            -width, width, shape=shape, dtype=torch.int64, device=device
        )
        observation_spec["physical_state"] = Bounded(
            torch.tensor([-1, -width], device=device).expand(*shape, 2),
            torch.tensor([width - 1, width], device=device).expand(*shape, 2),
            shape=(*shape, 2),
            dtype=torch.int64,
            device=device,
        )
        observation_spec["target_found"] = Categorical(2, shape=shape, dtype=torch.bool, device=device)
        return observation_spec
