"""Physically equivalent states across object widths (the paper's eqs. 5-6)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_stereonav.geometry import equivalent_pseudo_disparity, equivalent_x_left

__all__ = ["WidthEquivalence"]


class WidthEquivalence(Transform):
    """Maps ``d'`` seen on a width-``W2`` object to the equivalent ``d'`` of width ``W1``.

    ``d'_1 = (b - W1) d'_2 / (b - W2)`` (eq. 5), rounded to the nearest integer
    (ties to even) so that the result is again a physical state of the integer
    grid a map and policy were learnt on. ``x_left`` is unchanged (the paper:
    it does not depend on the width). Writes ``pseudo_disparity`` and
    ``physical_state``.

    With ``shift_x_left`` the target is taken to stand centred where it is, so its
    left edge moves by half the imaged width difference:
    ``x_1 = x_2 + (W2 - W1) d'_2 / (2 (b - W2))``
    (:func:`~torchrl_stereonav.geometry.equivalent_x_left`), rounded like ``d'`` and
    kept inside the image (``[0, image_width - 1]``: an equivalent edge off the image is
    a state the map never saw; its nearest column is the nearest state it did); it
    also writes ``x_left``. The paper's equivalence leaves ``x_left``, which maps a
    narrower target's states to the reference's as if it had grown to the right
    (``docs/reproduction.md``, width transfer, measures both).

    ``W2`` is either given, or estimated online per robot from the real
    disparity and ``d'`` of every observation of the episode so far (eq. 6):
    ``W2 = b * sum(d - d') / sum(d)``, the ``d``-weighted mean of the
    single-observation estimates ``b (d - d') / d`` (whose error, one pixel of
    ``d'``, is ``b / d``: near views count more). The estimate restarts at each
    reset; it is written to ``width_estimate``.

    An estimate at or past the baseline (``|b - W2| < min_gap``, or ``W2`` on the other
    side of ``b`` from ``W1``) is the quantisation of a far target's one-pixel ``d'``,
    not a width: the target's true width lies on the reference's side (StereoNavConfig
    requires ``target_width < baseline``). It is taken as ``b -/+ min_gap`` (the
    nearest width eq. 5 admits), flagged per robot in ``width_clipped`` and counted:
    ``clipped_steps`` of ``estimated_steps`` robot-observations so far.

    Args:
        reference_width: ``W1``, the width the map and policy were learnt with (metres).

    Keyword Args:
        width: ``W2`` in metres; ``None`` estimates it online.
        baseline: stereo baseline ``b`` in metres (paper: 0.08).
        min_gap: smallest allowed ``|b - W|``; at ``W = b`` ``d'`` carries no distance (eq. 4).
        shift_x_left: map ``x_left`` too (the centred target above); False: the paper's.
        image_width: the image's columns, for ``shift_x_left``; ``None`` reads them from the
            env's ``x_left`` spec (the transform must then sit in a ``TransformedEnv``).

    Raises:
        ValueError: if a given width or the reference width is within ``min_gap`` of the
            baseline.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_stereonav import StereoNavEnv
        >>> start = TensorDict({"start_pose": torch.tensor([1.5, 2.0, 0.0], dtype=torch.float64)}, [])
        >>> narrow = StereoNavEnv(target_width=0.03)              # a 3-cm target, 0.5 m ahead
        >>> narrow.reset(start.clone(), set_state=True)["pseudo_disparity"].item()
        27
        >>> env = TransformedEnv(narrow, WidthEquivalence(0.06, width=0.03))
        >>> env.reset(start.clone(), set_state=True)["pseudo_disparity"].item()  # 27 * 0.4 = 10.8
        11
        >>> StereoNavEnv().reset(start.clone(), set_state=True)["pseudo_disparity"].item()  # 6 cm
        11
    """

    def __init__(
        self,
        reference_width: float,
        *,
        width: float | None = None,
        baseline: float = 0.08,
        min_gap: float = 1e-3,
        shift_x_left: bool = False,
        image_width: int | None = None,
    ) -> None:
        if not baseline > 0:
            raise ValueError(f"baseline must be > 0, got {baseline!r}")
        if not reference_width > 0:
            raise ValueError(f"reference_width must be > 0, got {reference_width!r}")
        if abs(baseline - reference_width) < min_gap:
            raise ValueError(
                f"reference_width {reference_width} is within {min_gap} m of the baseline "
                f"{baseline}: pseudo-disparity carries no distance there (eq. 4)"
            )
        if width is not None and (not width > 0 or abs(baseline - width) < min_gap):
            raise ValueError(
                f"width must be > 0 and differ from the baseline {baseline} by at least "
                f"{min_gap} m, got {width!r}"
            )
        if not isinstance(shift_x_left, bool):
            raise TypeError(f"shift_x_left must be a bool, got {shift_x_left!r}")
        if image_width is not None and (isinstance(image_width, bool) or not isinstance(image_width, int)
                                        or image_width < 1):  # fmt: skip
            raise ValueError(f"image_width must be an int >= 1 or None, got {image_width!r}")
        in_keys = ["pseudo_disparity", "x_left"] + ([] if width is not None else ["disparity"])
        out_keys = ["pseudo_disparity", "physical_state"] + ([] if width is not None else ["width_estimate",
                                                                                          "width_clipped"])
        super().__init__(in_keys=in_keys, out_keys=out_keys + (["x_left"] if shift_x_left else []))
        self.reference_width, self.width = reference_width, width
        self.baseline, self.min_gap = baseline, min_gap
        self.shift_x_left, self.image_width = shift_x_left, image_width
        self._sums: tuple[torch.Tensor, torch.Tensor] | None = None
        self.clipped_steps = 0
        self.estimated_steps = 0

    def _width(
        self, tensordict: TensorDictBase, pseudo_disparity: torch.Tensor, rows: torch.Tensor | None
    ) -> torch.Tensor | float:
        if self.width is not None:
            return self.width
        disparity = tensordict.get("disparity").double()
        gap, total = disparity - pseudo_disparity.double(), disparity
        if self._sums is None or self._sums[0].shape != gap.shape:
            self._sums = (torch.zeros_like(gap), torch.zeros_like(gap))
        if rows is not None:  # a partial reset: only the restarted robots observe anew
            gap, total = gap * rows, total * rows
        self._sums = (self._sums[0] + gap, self._sums[1] + total)
        estimate = self.baseline * self._sums[0] / self._sums[1]
        side = 1.0 if self.reference_width < self.baseline else -1.0
        clipped = side * (self.baseline - estimate) < self.min_gap
        estimate = torch.where(clipped, self.baseline - side * self.min_gap, estimate)
        observed = clipped if rows is None else clipped & rows
        self.clipped_steps += int(observed.sum())
        self.estimated_steps += clipped.numel() if rows is None else int(rows.sum())
        tensordict.set("width_estimate", estimate.float())
        tensordict.set("width_clipped", clipped)
        return estimate

    def _call(self, next_tensordict: TensorDictBase, rows: torch.Tensor | None = None) -> TensorDictBase:
        pseudo_disparity = next_tensordict.get("pseudo_disparity")
        width = self._width(next_tensordict, pseudo_disparity, rows)
        try:
            mapped = equivalent_pseudo_disparity(
                pseudo_disparity.double(),
                width=width,
                reference_width=self.reference_width,
                baseline=self.baseline,
                min_gap=self.min_gap,
            )
        except ValueError as error:
            raise ValueError(f"WidthEquivalence: {error}") from None
        x_left = next_tensordict.get("x_left")
        if self.shift_x_left:
            shifted = equivalent_x_left(x_left, pseudo_disparity, width=width, reference_width=self.reference_width,
                                        baseline=self.baseline, min_gap=self.min_gap)  # fmt: skip
            x_left = torch.round(shifted).long().clamp(0, self._last_column()).to(x_left.dtype)
            next_tensordict.set("x_left", x_left)
        mapped = torch.round(mapped).long()
        next_tensordict.set("pseudo_disparity", mapped)
        next_tensordict.set("physical_state", torch.stack((x_left.long(), mapped), dim=-1))
        return next_tensordict

    def _last_column(self) -> int:
        """The last image column: ``image_width - 1``, or the parent env's ``x_left`` bound."""
        if self.image_width is None:
            parent = self.parent
            if parent is None:
                raise ValueError("WidthEquivalence(shift_x_left=True) outside an env needs image_width (the image's "
                                 "columns)")  # fmt: skip
            self.image_width = int(parent.observation_spec["x_left"].space.high.max()) + 1
        return self.image_width - 1

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        rows = None
        if self._sums is not None:
            if reset is None:
                self._sums = None
            else:
                rows = reset.reshape(self._sums[0].shape)
                self._sums = (self._sums[0] * ~rows, self._sums[1] * ~rows)
        return self._call(tensordict_reset, rows)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        missing = [key for key in self.in_keys if key not in observation_spec.keys()]
        if missing:
            raise KeyError(
                f"WidthEquivalence reads {missing}, which the env does not emit; use "
                "StereoNavConfig(column_features=True) (the default)"
            )
        spec = observation_spec["pseudo_disparity"]
        shape, device = spec.shape, spec.device
        gap = self.min_gap if self.width is None else abs(self.baseline - self.width)
        scale = abs(self.baseline - self.reference_width) / gap
        largest = max(abs(int(spec.space.low.min())), abs(int(spec.space.high.max())))
        bound = int(min(2**31, largest * scale + 1))
        observation_spec["pseudo_disparity"] = Bounded(-bound, bound, shape=shape, dtype=torch.int64,
                                                       device=device)  # fmt: skip
        x_spec = observation_spec["x_left"]
        observation_spec["physical_state"] = Bounded(
            torch.tensor([int(x_spec.space.low.min()), -bound], device=device).expand(*shape, 2),
            torch.tensor([int(x_spec.space.high.max()), bound], device=device).expand(*shape, 2),
            shape=(*shape, 2),
            dtype=torch.int64,
            device=device,
        )
        if self.width is None:
            observation_spec["width_estimate"] = Unbounded(shape=shape, dtype=torch.float32, device=device)
            observation_spec["width_clipped"] = Categorical(2, shape=shape, dtype=torch.bool, device=device)
        return observation_spec
