"""The hybrid state map as a TorchRL observation transform (a thin adapter).

The map itself (partition, lookup, experience lists, splitting) lives in
:mod:`torchrl_stereonav.statemap`; :class:`HybridStateQuantizer` writes the
cell id of every observation's physical state and offers the map's methods.

Specs
    ``state_index`` is declared as ``Categorical(max_cells)``: a fixed capacity,
    so specs never go stale as cells split and ``check_env_specs`` passes after
    any number of splits. Put the quantizer on the outer env (not inside
    ``ParallelEnv`` workers): it is mutated by splits.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Categorical, Composite
from torchrl.envs.transforms import Transform

from torchrl_stereonav.config import PAPER
from torchrl_stereonav.statemap import HybridStateMap, SplitResult, log_edges, uniform_edges
from torchrl_stereonav.statemap.map import D_RANGE, check_settings

__all__ = ["CellLookup", "HybridStateQuantizer", "SplitResult", "StateIndexRelookup", "log_edges", "uniform_edges"]

_PAPER_IMAGE_WIDTH, _PAPER_ACTIONS = 320, 5


class HybridStateQuantizer(Transform):
    """Maps the physical state ``(x_left, d')`` to a splittable conceptual cell id.

    A TorchRL ``Transform`` over a :class:`~torchrl_stereonav.statemap.HybridStateMap`
    (``quantizer.map``): see there for the grid, the static cut, splitting and ids.

    Args:
        n_x: uniform ``x_left`` segments (paper: 10; Figure 7 also 320 and 3).
        n_d: logarithmic ``d'`` regions (paper: 7).

    Keyword Args:
        runs: ``None`` (one map) or R: R independent maps, for envs of batch
            ``[R, B]`` (runs as a batch dimension).
        d_edges: explicit inner ``d'`` edges (``n_d - 1`` increasing ints).
        image_width: the ``x_left`` range. Default: read from the parent env's
            ``physical_state`` spec when the map is first used (the paper's 320
            for a quantizer used on its own).
        d_range: ``(d_low, d_high)``, the integer ``d'`` rows of the physical grid.
        num_actions: actions with experience lists. Default: the parent env's
            action count (the paper's 5 on its own).
        max_cells: capacity of each run's map, declared in the spec of ``state_index``.
        in_key: the physical-state entry (``[..., 2]`` int64).
        out_key: the cell-id entry.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_stereonav import StereoNavEnv
        >>> quantizer = HybridStateQuantizer(10, 7)
        >>> env = TransformedEnv(StereoNavEnv(seed=0, image_width=160), quantizer)
        >>> quantizer.image_width, quantizer.num_cells     # the width comes from the env
        (160, 70)
        >>> int(env.reset()["state_index"]) in range(70)
        True
    """

    def __init__(
        self,
        n_x: int = PAPER.n_x,
        n_d: int = PAPER.n_d,
        *,
        runs: int | None = None,
        d_edges: Sequence[int] | None = None,
        image_width: int | None = None,
        d_range: tuple[int, int] = D_RANGE,
        num_actions: int | None = None,
        max_cells: int = PAPER.max_cells,
        in_key: str = "physical_state",
        out_key: str = "state_index",
    ) -> None:
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self._settings = dict(n_x=n_x, n_d=n_d, runs=runs, d_edges=d_edges, d_range=d_range, max_cells=max_cells)
        self._given = {"image_width": image_width, "num_actions": num_actions}
        self._map: HybridStateMap | None = None
        if image_width is not None and num_actions is not None:
            self._build(image_width, num_actions)
        else:  # validate the other settings now, not at first use
            check_settings(**self._settings,
                           image_width=_PAPER_IMAGE_WIDTH if image_width is None else image_width,
                           num_actions=_PAPER_ACTIONS if num_actions is None else num_actions)  # fmt: skip

    # ------------------------------------------------------------------ the map
    def _build(self, image_width: int, num_actions: int) -> None:
        self._map = HybridStateMap(**self._settings, image_width=image_width, num_actions=num_actions)

    def _parent_sizes(self) -> tuple[int | None, int | None]:
        parent = self.parent
        if parent is None:
            return None, None
        spec = parent.full_observation_spec.get(self.in_keys[0], None)
        width = None
        if spec is not None and getattr(spec, "space", None) is not None and hasattr(spec.space, "high"):
            width = int(spec.space.high.reshape(-1, 2)[0, 0]) + 1
        actions = getattr(getattr(parent.full_action_spec.get("action", None), "space", None), "n", None)
        return width, actions

    @property
    def map(self) -> HybridStateMap:
        """The :class:`~torchrl_stereonav.statemap.HybridStateMap` (built at first use)."""
        if self._map is None:
            width, actions = self._parent_sizes()
            given_width, given_actions = self._given["image_width"], self._given["num_actions"]
            width = given_width if given_width is not None else (width or _PAPER_IMAGE_WIDTH)
            actions = given_actions if given_actions is not None else (actions or _PAPER_ACTIONS)
            self._build(width, actions)
        return self._map

    def set_container(self, container) -> None:
        super().set_container(container)
        if self._map is not None:
            width, actions = self._parent_sizes()
            for name, theirs in (("image_width", width), ("num_actions", actions)):
                mine = getattr(self._map, name)
                if theirs is not None and theirs != mine:
                    raise ValueError(
                        f"the quantizer's {name} is {mine} but its env has {theirs}; build it with "
                        f"{name}=None to read it from the env"
                    )

    def clone(self) -> HybridStateQuantizer:
        """A deep copy: its map (cells and experience) splits independently of this one."""
        copy = type(self)(**self._settings, image_width=self.map.image_width,
                          num_actions=self.map.num_actions, in_key=self.in_keys[0],
                          out_key=self.out_keys[0])  # fmt: skip
        copy.map.load_state_dict(self.map.state_dict())
        return copy.to(self.map.table.device)

    # The map's API, for code that holds the transform.
    runs = property(lambda self: self.map.runs)
    num_cells = property(lambda self: self.map.num_cells, doc="Cells per run (an int without runs).")
    initial_cells = property(lambda self: self.map.initial_cells)
    max_cells = property(lambda self: self.map.max_cells)
    image_width = property(lambda self: self.map.image_width)
    num_actions = property(lambda self: self.map.num_actions)
    n_x = property(lambda self: self.map.n_x)
    n_d = property(lambda self: self.map.n_d)
    d_edges = property(lambda self: self.map.d_edges)
    d_low = property(lambda self: self.map.d_low)
    d_high = property(lambda self: self.map.d_high)
    x_edges = property(lambda self: self.map.x_edges)

    def lookup(self, physical_state: torch.Tensor) -> torch.Tensor:
        """Cell ids of ``[..., 2]`` physical states (:meth:`HybridStateMap.lookup`)."""
        return self.map.lookup(physical_state)

    def record(self, physical_state, action, failed, mask=None) -> None:
        """:meth:`HybridStateMap.record`."""
        self.map.record(physical_state, action, failed, mask)

    def split(self, cell: int, run: int = 0) -> SplitResult:
        """:meth:`HybridStateMap.split`."""
        return self.map.split(cell, run)

    def experience(self, cell: int, run: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`HybridStateMap.experience`."""
        return self.map.experience(cell, run)

    def ambiguous_actions(self, cell: int, run: int = 0) -> torch.Tensor:
        """:meth:`HybridStateMap.ambiguous_actions`."""
        return self.map.ambiguous_actions(cell, run)

    # ------------------------------------------------------------------ transform
    def _apply_transform(self, physical_state: torch.Tensor) -> torch.Tensor:
        return self.map.lookup(physical_state).to(physical_state.device)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # One entry in, one out: skip the generic key loop (this runs every step).
        physical_state = next_tensordict.get(self.in_keys[0])
        return next_tensordict.set(self.out_keys[0], self._apply_transform(physical_state))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        in_spec = observation_spec[self.in_keys[0]]
        observation_spec[self.out_keys[0]] = Categorical(
            self._settings["max_cells"], shape=in_spec.shape[:-1], dtype=torch.int64, device=in_spec.device,
        )  # fmt: skip
        return observation_spec

    # ------------------------------------------------------------------ state
    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        if any(key.startswith(prefix + "_map.") for key in state_dict):
            self.map  # build it first, so that its buffers receive the saved ones
        # (an unbuilt map saves nothing, and loading nothing builds nothing: TorchRL's
        # EnvCreator reloads a fresh env's state dict with strict=False)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def __repr__(self) -> str:
        built = repr(self._map) if self._map is not None else "unbuilt"
        return f"{type(self).__name__}({built})"


class StateIndexRelookup(Transform):
    """A replay-buffer transform: the cells of stored transitions, looked up again in the current map.

    Cell ids in a replay buffer are those of the map when the step was taken; a split
    since then moves part of a cell to a new id. Given as ``transform=`` to a TorchRL
    replay buffer, this recomputes ``state_index`` and ``("next", "state_index")``
    from the stored ``physical_state`` at every sample, so replayed data always names
    today's cells. With runs (a quantizer of ``runs=R``), the stored transitions carry
    their run in ``"run"`` (:class:`~torchrl_stereonav.training.OnlineTrainer` adds it).

    Args:
        quantizer: the :class:`HybridStateQuantizer` (or its map) the learner uses.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> quantizer = HybridStateQuantizer(10, 7)
        >>> buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10), batch_size=1,
        ...                                 transform=StateIndexRelookup(quantizer))
        >>> step = TensorDict({"physical_state": torch.tensor([[45, 3]]), "state_index": torch.tensor([0]),
        ...                    "next": {"physical_state": torch.tensor([[45, 3]]), "state_index": torch.tensor([0])}}, [1])
        >>> _ = buffer.extend(step)
        >>> int(buffer.sample()["state_index"]), int(buffer.sample()["next", "state_index"])   # not the stored 0
        (9, 9)
    """

    def __init__(self, quantizer: HybridStateQuantizer | HybridStateMap) -> None:
        if not isinstance(quantizer, (HybridStateQuantizer, HybridStateMap)):
            raise TypeError(f"quantizer must be a HybridStateQuantizer or HybridStateMap, got {type(quantizer).__name__}")
        super().__init__(in_keys=["physical_state"], out_keys=["state_index"])
        self._source = [quantizer]  # a list: not registered as a submodule (its map is the learner's)

    @property
    def map(self) -> HybridStateMap:
        source = self._source[0]
        return source.map if isinstance(source, HybridStateQuantizer) else source

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        cells = self.map
        run = tensordict.get("run", None)
        if cells.runs is not None and run is None:
            raise KeyError("a map of runs needs each stored transition's 'run' entry to look its cells up")
        for prefix in ((), ("next",)):
            physical = tensordict.get((*prefix, "physical_state"), None)
            if physical is None:
                continue
            if cells.runs is None:
                index = cells.lookup(physical)
            else:  # one lookup per row in its own run's map
                x, d = cells.grid_index(physical.reshape(-1, 2))
                index = cells.table[run.reshape(-1).to(cells.table.device), x, d].reshape(physical.shape[:-1])
            tensordict.set((*prefix, "state_index"), index.to(physical.device))
        return tensordict

    _call = forward


class CellLookup(TensorDictModuleBase):
    """The map lookup as the first module of a policy: ``physical_state`` -> ``state_index``.

    The quantizer maps states inside the env; TorchRL's multi-process collectors
    copy the env into their workers, where its map would never see the learner's
    splits. Put the lookup in the policy instead: the map's buffers (shared with
    ``quantizer``) are then part of the policy's weights, and
    ``collector.update_policy_weights_()`` sends every split to the workers with the
    table (both have a fixed size, so nothing is ever resized). Use it with the bare
    ``StereoNavEnv`` in the workers:
    ``TensorDictSequential(CellLookup(quantizer), TabularQ(...), PaperExploration(...))``.

    Args:
        quantizer: the :class:`HybridStateQuantizer` (or its map) the learner splits.

    Examples:
        >>> from tensordict import TensorDict
        >>> quantizer = HybridStateQuantizer(10, 7)
        >>> lookup = CellLookup(quantizer)
        >>> int(lookup(TensorDict({"physical_state": torch.tensor([45, 3])}, []))["state_index"])
        9
        >>> sorted(lookup.state_dict())   # the map travels with the policy's weights
        ['map.boxes', 'map.cells', 'map.fail', 'map.parents', 'map.succeed', 'map.table']
    """

    def __init__(self, quantizer: HybridStateQuantizer | HybridStateMap, in_key: str = "physical_state",
                 out_key: str = "state_index") -> None:  # fmt: skip
        super().__init__()
        if not isinstance(quantizer, (HybridStateQuantizer, HybridStateMap)):
            raise TypeError(f"quantizer must be a HybridStateQuantizer or HybridStateMap, got {type(quantizer).__name__}")
        self.map = quantizer.map if isinstance(quantizer, HybridStateQuantizer) else quantizer
        self.in_keys, self.out_keys = [in_key], [out_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        physical_state = tensordict.get(self.in_keys[0])
        return tensordict.set(self.out_keys[0], self.map.lookup(physical_state).to(physical_state.device))
