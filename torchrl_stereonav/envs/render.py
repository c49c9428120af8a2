"""Stereo image rendering of the target (the paper's Figure 5 (b)-(c)).

The renderer draws the target's rectangle over a plain background with exactly
the pixel-coverage rule of :func:`torchrl_stereonav.geometry.covered_columns`,
so the left-most target column of a rendered left image *is* the env's
``x_left`` and the right-most target column of the right image *is* its
``x_right``.
"""

from __future__ import annotations

import numpy as np
import torch

from torchrl_stereonav.core import as_array, physics
from torchrl_stereonav.geometry import StereoRig, covered_columns, target_rows

__all__ = ["StereoRenderer"]


class StereoRenderer:
    """Batched renderer of the left and right images, in TorchRL's pixel layout.

    Images are uint8 ``[..., H, W, 3]`` (channels last, as TorchRL pixel envs
    emit before :class:`~torchrl.envs.transforms.ToTensorImage`).

    Args:
        rig: the stereo pair.
        target_height: height of the floor-standing target, metres.
        background: grey level of the plain background, 0-255.
        foreground: grey level of the target, 0-255.
        device: where the images are made.

    Examples:
        >>> from torchrl_stereonav.geometry import target_edges
        >>> rig = StereoRig()
        >>> renderer = StereoRenderer(rig, target_height=0.15, background=200, foreground=0)
        >>> relative = torch.tensor([[0.0, 1.0]])
        >>> left, right = renderer(target_edges(rig, relative, 0.06), relative[..., 1])
        >>> left.shape, left.dtype
        (torch.Size([1, 240, 320, 3]), torch.uint8)
        >>> (left[0, 120, :, 0] == 0).nonzero().flatten()[[0, -1]].tolist()
        [162, 179]
    """

    def __init__(
        self,
        rig: StereoRig,
        *,
        target_height: float,
        background: int,
        foreground: int,
        device: torch.device | str | None = None,
    ) -> None:
        self.rig = rig
        self.target_height = target_height
        self._columns = torch.arange(rig.image_width, device=device)
        self._row_index = torch.arange(rig.image_height, device=device)
        self._background = background
        self._view = physics.view_params(rig, target_height, background, foreground)
        # uint8 arithmetic wraps modulo 256, so background + mask * (foreground - background)
        # is exact for either order of the two grey levels.
        self._step = (foreground - background) % 256

    def blocks(self, edges: torch.Tensor, depth: torch.Tensor, block: tuple[int, int]) -> torch.Tensor:
        """Both images drawn directly at a network's resolution: grey levels in ``[0, 1]``,
        each pixel the mean over a ``block = (rows, columns)`` block of the full image.

        The target covers a rectangle of whole pixels, so the number of its pixels in a block
        is (its rows in the block's rows) x (its columns in the block's columns): the blocks
        are computed from the rectangle's edges alone, never from a full image. The result
        equals :meth:`__call__`'s images, scaled to ``[0, 1]`` (TorchRL's ``ToTensorImage``)
        and averaged over the blocks (``avg_pool2d``), to float rounding (tested).

        Args:
            edges: ``[..., 4]`` as for :meth:`__call__`.
            depth: ``[...]`` as for :meth:`__call__`.
            block: ``(rows, columns)`` dividing the image's height and width.

        Returns:
            float32 ``[..., 2, H / rows, W / columns]``: the left image, then the right one.
        """
        rows, cols = block
        edges = torch.cat((edges, depth.unsqueeze(-1)), dim=-1)
        n = depth.numel()
        out = np.empty((n, 2, self.rig.image_height // rows, self.rig.image_width // cols), dtype=np.float32)
        physics.block_images(self._view, as_array(edges, np.float64, n, 5), rows, cols, out)
        return torch.from_numpy(out).reshape(*depth.shape, *out.shape[1:]).to(depth.device)

    def _column_mask(self, u_lo: torch.Tensor, u_hi: torch.Tensor) -> torch.Tensor:
        first, last = covered_columns(u_lo, u_hi)
        return (self._columns >= first.unsqueeze(-1)) & (self._columns <= last.unsqueeze(-1))

    def __call__(self, edges: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Renders both images.

        Args:
            edges: ``[..., 4]`` from :func:`~torchrl_stereonav.geometry.target_edges`.
            depth: ``[...]`` forward distance ``Z`` of the target; where it is not
                positive the target is behind the rig and nothing is drawn.

        Returns:
            ``(left, right)`` uint8 images ``[..., H, W, 3]``.
        """
        first_row, last_row = target_rows(self.rig, depth, self.target_height)
        last_row = torch.where(depth > 0, last_row, first_row - 1)  # nothing behind the rig
        rows = ((self._row_index >= first_row.unsqueeze(-1)) & (self._row_index <= last_row.unsqueeze(-1))).unsqueeze(-1)
        images = []
        for lo, hi in ((0, 1), (2, 3)):
            mask = rows & self._column_mask(edges[..., lo], edges[..., hi]).unsqueeze(-2)
            plane = mask.to(torch.uint8).mul_(self._step).add_(self._background)
            images.append(plane.unsqueeze(-1).expand(*plane.shape, 3).contiguous())
        return images[0], images[1]
