"""Float observations and scaled rewards for networks: what a stock TorchRL pipeline reads."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from torchrl_stereonav.config import check_real
from torchrl_stereonav.envs.stereo_nav import DISPARITY_SCALE, scale_physical_state  # noqa: F401

__all__ = ["FloatObservation"]

class FloatObservation(Transform):
    """Writes a float32 ``observation`` from ``physical_state`` and scales the reward.

    TorchRL's losses, actors and ``MLP`` expect a float ``observation`` and rewards of order
    one; the env gives int64 ``(x_left, d')`` and rewards of +-1000. This transform is the one
    place that casts and scales (:func:`~torchrl_stereonav.envs.scale_physical_state`), so a
    stock pipeline (``ClipPPOLoss``, ``DQNLoss``, ``QValueActor`` reading ``"observation"``)
    plugs in as it is. It reads ``physical_state`` wherever it comes from (the env, a
    :class:`~torchrl_stereonav.transforms.TargetDetector`, a
    :class:`~torchrl_stereonav.transforms.WidthEquivalence`); on the env's own
    ``physical_state``, ``StereoNavConfig(float_observation=True)`` writes the same
    ``observation`` at a fraction of a transform's cost per step.

    Observation (added):
        ``observation``: float32 ``[..., 2]``, ``x_left`` mapped to ``[-1, 1]`` and
        ``d' / disparity_scale``.

    Rewards:
        ``reward * reward_scale`` (default ``1 / 1000``: a catch +1, a lost step -1 in the
        paper's task). The env's ``reward_spec`` stays ``Unbounded`` float32.

    Keyword Args:
        image_width: the env's image columns; None reads them from the ``physical_state``
            spec (the transform must then sit in a ``TransformedEnv``).
        disparity_scale: pixels of d' per unit (:data:`DISPARITY_SCALE`).
        reward_scale: factor on the reward, in ``(0, 1]``.

    Examples:
        >>> from torchrl.envs import TransformedEnv, check_env_specs
        >>> from torchrl_stereonav import StereoNavEnv
        >>> env = TransformedEnv(StereoNavEnv(batch_size=[4], seed=0), FloatObservation())
        >>> check_env_specs(env)
        >>> td = env.rollout(3)
        >>> td["observation"].dtype, td["next", "observation"].shape
        (torch.float32, torch.Size([4, 3, 2]))
        >>> set(td["next", "reward"].unique().tolist()) <= {-1.0, 0.0, 1.0}
        True
    """

    def __init__(self, *, image_width: int | None = None, disparity_scale: float = DISPARITY_SCALE,
                 reward_scale: float = 1e-3) -> None:  # fmt: skip
        if image_width is not None and (isinstance(image_width, bool) or not isinstance(image_width, int)
                                        or image_width < 2):  # fmt: skip
            raise ValueError(f"image_width must be an int >= 2 or None, got {image_width!r}")
        check_real("disparity_scale", disparity_scale, 0.0, float("inf"), open_low=True)
        check_real("reward_scale", reward_scale, 0.0, 1.0, open_low=True)
        super().__init__(in_keys=["physical_state"], out_keys=["observation"])
        self._image_width = image_width
        self.disparity_scale = float(disparity_scale)
        self.reward_scale = float(reward_scale)

    @property
    def image_width(self) -> int:
        if self._image_width is None:
            parent = self.parent
            if parent is None:
                raise ValueError("FloatObservation needs image_width outside a TransformedEnv")
            self._image_width = int(parent.full_observation_spec["physical_state"].space.high[..., 0].max()) + 1
        return self._image_width

    def _observe(self, tensordict: TensorDictBase) -> TensorDictBase:
        physical = tensordict.get("physical_state")
        return tensordict.set("observation", scale_physical_state(physical, self.image_width, self.disparity_scale))

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get("reward", None)
        if reward is not None:
            next_tensordict.set("reward", reward * self.reward_scale)
        return self._observe(next_tensordict)

    forward = _observe

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._observe(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = observation_spec["physical_state"]
        high = spec.space.high.to(torch.float32)
        low = spec.space.low.to(torch.float32)
        width = self._image_width if self._image_width is not None else int(high[..., 0].max()) + 1
        self._image_width = width
        scaled_low = scale_physical_state(low, width, self.disparity_scale)
        scaled_high = scale_physical_state(high, width, self.disparity_scale)
        observation_spec["observation"] = Bounded(scaled_low, scaled_high, shape=spec.shape, dtype=torch.float32,
                                                  device=spec.device)  # fmt: skip
        return observation_spec
