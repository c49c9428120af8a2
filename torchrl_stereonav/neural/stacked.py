"""Many seeds' networks as one module: stacked parameters, one batched matmul per layer.

The habit of the tabular runs, and of PureJaxRL, for networks: the N seeds of a run are
one program. A layer's weights are ``[N, in, out]`` and its forward is one
``torch.baddbmm`` over the seed dimension, so 32 seeds cost about one kernel launch a layer
instead of 32 (on this 2-core CPU ``bmm`` acted on 256 rows in 72 us against 306 us for
``torch.vmap`` over ``TensorDict.from_modules``). Seed ``s``'s parameters are drawn from a
``torch.Generator`` seeded with ``s`` alone, so a stack of ``[s]`` is seed ``s`` of any
stack, to float rounding.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from torchrl_stereonav.config import check_choice, check_int, check_seeds

__all__ = ["ACTIVATIONS", "PADDED_OUTPUTS", "ColumnProfile", "StackedMLP", "StackedQValue"]

ACTIVATIONS = {"relu": torch.relu, "tanh": torch.tanh}
"""The hidden layers' nonlinearities, by name."""

PADDED_OUTPUTS = 16
"""The last layer computes at least this many columns; the extra ones are zero weights whose
outputs are sliced off, so their gradients are zero and Adam leaves them at zero. MKL's batched
matmul is slow for narrow matrices: a double-DQN update of 32 stacked 2-64-64-5 MLPs (batch 128
each) took 5.5 ms forward and backward with 5 output columns, 2.4 ms with 16 (2-core CPU)."""


class StackedMLP(nn.Module):
    """``len(seeds)`` independent MLPs, one per seed, stacked: ``[N, ..., in] -> [N, ..., out]``.

    Each layer is ``nn.Linear``'s: weights and biases uniform in ``+-1/sqrt(fan_in)``, drawn
    for seed ``s`` from ``torch.Generator().manual_seed(s)``, layer by layer. The last layer
    is padded with zero columns to :data:`PADDED_OUTPUTS` (speed only: they never change).

    With ``dueling`` the last layer has ``out + 1`` units, a state value ``V`` and advantages
    ``A``, combined as ``V + A - mean(A)`` (Wang et al. 2016).

    Args:
        in_features: inputs per row.
        out_features: outputs per row (one per action for a Q network).

    Keyword Args:
        seeds: one network per seed, in this order.
        hidden: widths of the hidden layers.
        activation: ``"relu"`` or ``"tanh"``.
        dueling: the dueling head above.
        device: where the parameters live.

    Examples:
        >>> net = StackedMLP(2, 5, seeds=[0, 1, 2], hidden=(16,))
        >>> net(torch.zeros(3, 7, 2)).shape
        torch.Size([3, 7, 5])
        >>> alone = StackedMLP(2, 5, seeds=[1], hidden=(16,))
        >>> x = torch.randn(3, 7, 2)
        >>> torch.allclose(net(x)[1], alone(x[1:2])[0], atol=1e-6)
        True
    """

    def __init__(self, in_features: int, out_features: int, *, seeds: Sequence[int], hidden: Sequence[int] = (64, 64),
                 activation: str = "relu", dueling: bool = False,
                 device: torch.device | str | None = None) -> None:  # fmt: skip
        super().__init__()
        check_int("in_features", in_features, 1)
        check_int("out_features", out_features, 1)
        self.seeds = check_seeds("seeds", tuple(seeds))
        hidden = tuple(hidden)
        for width in hidden:
            check_int("hidden", width, 1)
        check_choice("activation", activation, tuple(ACTIVATIONS))
        self.in_features, self.out_features = in_features, out_features
        self.activation, self.dueling = activation, bool(dueling)
        self._heads = out_features + (1 if dueling else 0)
        sizes = (in_features, *hidden, self._heads)
        generators = [torch.Generator().manual_seed(seed) for seed in self.seeds]
        weights, biases = [], []
        for layer, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.stack([(torch.rand(fan_in, fan_out, generator=g) * 2 - 1) * bound for g in generators])
            b = torch.stack([(torch.rand(1, fan_out, generator=g) * 2 - 1) * bound for g in generators])
            if layer == len(sizes) - 2 and fan_out < PADDED_OUTPUTS:
                pad = PADDED_OUTPUTS - fan_out
                w = torch.nn.functional.pad(w, (0, pad))
                b = torch.nn.functional.pad(b, (0, pad))
            weights.append(nn.Parameter(w.to(device)))
            biases.append(nn.Parameter(b.to(device)))
        self.weights = nn.ParameterList(weights)
        self.biases = nn.ParameterList(biases)

    @property
    def num_seeds(self) -> int:
        return len(self.seeds)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = self.num_seeds
        if x.dim() < 2 or x.shape[0] != n or x.shape[-1] != self.in_features:
            raise ValueError(f"StackedMLP takes [{n} seeds, ..., {self.in_features}] inputs, got {tuple(x.shape)}")
        lead = x.shape[1:-1]
        h = x.reshape(n, -1, self.in_features)
        act = ACTIVATIONS[self.activation]
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = act(h)
        h = h[..., : self._heads]
        if self.dueling:
            value, advantage = h[..., :1], h[..., 1:]
            h = value + advantage - advantage.mean(-1, keepdim=True)
        return h.reshape(n, *lead, self.out_features)

    def row_gradients(self, x: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Every row's action values and, per row, the gradient of its value of ``action``
        with respect to its own seed's parameters: what a trace per robot accumulates.

        ``x`` is ``[N, R, in]`` and ``action`` ``[N, R]``. Returns the values ``[N, R, out]``
        (detached) and one gradient per parameter of :meth:`parameters` (weights, then
        biases), ``[N, R, *parameter.shape[1:]]``. Autograd gives the gradient at each
        layer's output, which for row ``r`` depends on row ``r`` alone; a weight's gradient
        for the row is then its input times that gradient (an outer product), with no
        ``vmap`` over rows.
        """
        n = self.num_seeds
        if x.dim() != 3 or x.shape[0] != n or x.shape[-1] != self.in_features or action.shape != x.shape[:2]:
            raise ValueError(f"row_gradients takes [{n}, R, {self.in_features}] inputs and [{n}, R] actions, "
                             f"got {tuple(x.shape)} and {tuple(action.shape)}")  # fmt: skip
        act = ACTIVATIONS[self.activation]
        last = len(self.weights) - 1
        inputs, outputs = [], []
        with torch.enable_grad():
            h = x
            for i, (w, b) in enumerate(zip(self.weights, self.biases)):
                inputs.append(h)
                z = torch.baddbmm(b, h, w)
                outputs.append(z)
                h = act(z) if i < last else z
            h = h[..., : self._heads]
            if self.dueling:
                value, advantage = h[..., :1], h[..., 1:]
                h = value + advantage - advantage.mean(-1, keepdim=True)
            chosen = h.gather(-1, action.unsqueeze(-1)).sum()
            at_outputs = torch.autograd.grad(chosen, outputs)
        weights = [h_in.detach().unsqueeze(-1) * g.unsqueeze(-2) for h_in, g in zip(inputs, at_outputs)]
        biases = [g.unsqueeze(-2) for g in at_outputs]
        return h.detach(), weights + biases


class ColumnProfile(nn.Module):
    """A network's view of the env's ``pixels`` (``[..., 2, h, w]`` grey levels): per camera,
    the share of each block column the target covers, divided by the image's largest share,
    and the log of that largest share: ``[..., 2 w + 2]``.

    Why: the rows never enter the state (the paper's x_left and d' are columns), and a far
    target covers a few percent of a column (15 cm tall at 4 m: 10 of 240 rows), a change of
    about 1% of the raw grey level, which an MLP on raw pixels never picked out (0% caught
    after 131,072 steps, validation starts). Divided by its peak, the profile says where the
    target's edges are in both images (a partly covered block column keeps the sub-block
    edge as a fraction); the log of the peak says how tall, so how far, it is.

    Args:
        background: the env's background grey level (0-255).
        foreground: the target's grey level (0-255).

    Examples:
        >>> profile = ColumnProfile(200, 0)
        >>> pixels = torch.full((2, 1, 4), 200 / 255)
        >>> pixels[0, 0, 1], pixels[1, 0, 2] = 100 / 255, 150 / 255   # shares 0.5 and 0.25
        >>> [round(v, 3) for v in profile(pixels).tolist()]
        [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -0.693, -1.386]
    """

    def __init__(self, background: int, foreground: int) -> None:
        super().__init__()
        self.background = background / 255.0
        self.scale = 255.0 / (background - foreground)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        share = ((self.background - pixels) * self.scale).mean(-2)  # [..., 2, w]: the rows of each block column
        peak = share.amax(-1, keepdim=True).clamp_min(1e-4)
        return torch.cat(((share / peak).flatten(-2), peak.log().flatten(-2)), dim=-1)


class ProfileMLP(nn.Module):
    """:class:`ColumnProfile` then a :class:`StackedMLP` on it (``num_seeds`` as the MLP's)."""

    def __init__(self, profile: ColumnProfile, mlp: StackedMLP) -> None:
        super().__init__()
        self.profile, self.mlp = profile, mlp

    @property
    def num_seeds(self) -> int:
        return self.mlp.num_seeds

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.profile(pixels))


class StackedQValue(TensorDictModuleBase):
    """A stacked Q network as a TorchRL module: ``in_key`` ``[N, ..., in]`` -> ``"action_value"``.

    ``runs`` is the number of stacked seeds, which
    :func:`~torchrl_stereonav.training.evaluate` reads to test every seed on every start
    at once (an env of ``[runs, starts]``).

    Examples:
        >>> from tensordict import TensorDict
        >>> q = StackedQValue(StackedMLP(2, 5, seeds=[0, 1], hidden=(8,)))
        >>> q(TensorDict({"observation": torch.zeros(2, 3, 2)}, [2, 3]))["action_value"].shape
        torch.Size([2, 3, 5])
    """

    def __init__(self, net: nn.Module, in_key: str = "observation") -> None:
        super().__init__()
        self.net = net
        self.in_keys = [in_key]
        self.out_keys = ["action_value"]

    @property
    def runs(self) -> int:
        return self.net.num_seeds

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict.set("action_value", self.net(tensordict.get(self.in_keys[0])))
