"""Validation of loaded state: every entry of a checkpoint is checked before anything is applied."""

from __future__ import annotations

from typing import Sequence

import torch

__all__ = ["check_tensor", "checked_device", "is_seed"]


def check_tensor(
    where: str,
    name: str,
    value,
    *,
    dtype: torch.dtype,
    shape: Sequence[int | None] | None = None,
    low: float | None = None,
    high: float | None = None,
    finite: bool = False,
) -> torch.Tensor:
    """Returns ``value`` if it is a ``dtype`` tensor of ``shape`` (None: any size there)
    with values in ``[low, high]`` (and finite); else raises a ValueError naming ``where``
    and ``name``.

    Examples:
        >>> check_tensor("learner", "length", torch.tensor([0, 3]), dtype=torch.int64, shape=[2], low=0)
        tensor([0, 3])
        >>> check_tensor("learner", "length", torch.tensor([-1]), dtype=torch.int64, low=0)
        Traceback (most recent call last):
        ...
        ValueError: corrupted or mismatched checkpoint: learner 'length' must be >= 0, got a minimum of -1
    """

    def fail(reason: str) -> None:
        raise ValueError(f"corrupted or mismatched checkpoint: {where} {name!r} {reason}")

    if not isinstance(value, torch.Tensor):
        fail(f"must be a tensor, got {type(value).__name__}")
    if value.dtype != dtype:
        fail(f"must be {dtype}, got {value.dtype}")
    if shape is not None and (
        value.dim() != len(shape) or any(s is not None and v != s for v, s in zip(value.shape, shape))
    ):
        wanted = tuple("n" if s is None else s for s in shape)
        fail(f"must have shape {wanted}, got {tuple(value.shape)}")
    if value.numel() and value.is_floating_point() and (finite or low is not None or high is not None):
        if not bool(torch.isfinite(value).all()):
            fail("must be finite (it holds NaN or inf)")
    if value.numel() and low is not None and float(value.min()) < low:
        fail(f"must be >= {low:g}, got a minimum of {float(value.min()):g}")
    if value.numel() and high is not None and float(value.max()) > high:
        fail(f"must be <= {high:g}, got a maximum of {float(value.max()):g}")
    return value


def checked_device(device, name: str = "device") -> torch.device:
    """``device`` as a ``torch.device`` that can hold tensors here, or a ValueError naming ``name``."""
    if device is None:
        return torch.device("cpu")
    try:
        result = torch.device(device)
        torch.empty(0, device=result)
    except (RuntimeError, AssertionError, TypeError, ValueError) as error:
        raise ValueError(f"{name} {str(device)!r} is not usable on this machine ({error})") from None
    return result


def is_seed(value) -> bool:
    """An int a ``torch.Generator`` takes: ``[0, 2**64 - 1]`` (what ``Generator.seed()`` draws)."""
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**64
