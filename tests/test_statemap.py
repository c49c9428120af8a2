"""The state map (HybridStateMap) and its TorchRL adapter (HybridStateQuantizer): the static grid,
splitting (property-based), runs, TorchRL integration, state."""

from __future__ import annotations

import functools
import io

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.core.tabular import inherit
from torchrl_stereonav.statemap import HybridStateMap, MapFullError, SplitTrigger, log_edges, uniform_edges
from torchrl_stereonav.tabular import TabularQ
from torchrl_stereonav.transforms import HybridStateQuantizer


def states(*pairs) -> torch.Tensor:
    return torch.tensor(pairs, dtype=torch.int64).reshape(-1, 2)


# ----------------------------------------------------------------------------- static grid
def test_default_grid_is_10_by_7_with_power_of_two_d_edges():
    q = HybridStateMap()
    assert q.num_cells == q.initial_cells == 70
    assert q.x_edges == [0, 32, 64, 96, 128, 160, 192, 224, 256, 288, 320]
    assert q.d_edges == [1, 2, 4, 8, 16, 32]
    # cell = 7 * x_segment + d_region
    cases = {
        (0, -5): 0, (0, 0): 0, (0, 1): 1, (0, 3): 2, (0, 4): 3, (0, 15): 4, (0, 16): 5,
        (0, 31): 5, (0, 32): 6, (0, 10_000): 6, (31, 2): 2, (32, 2): 9, (319, -300): 63,
    }  # fmt: skip
    ids = q.lookup(states(*cases)).tolist()
    assert ids == list(cases.values())


@pytest.mark.parametrize("n_x, step", [(320, 1), (10, 32), (3, 106)])
def test_figure7_resolutions(n_x, step):
    q = HybridStateMap(n_x, 7)
    assert q.num_cells == 7 * n_x
    widths = [b - a for a, b in zip(q.x_edges, q.x_edges[1:])]
    assert min(widths) == step and max(widths) - min(widths) <= 1
    # Same d' regions for every resolution.
    assert q.d_edges == [1, 2, 4, 8, 16, 32]


def test_edges_helpers():
    assert uniform_edges(320, 3) == [0, 107, 213, 320]
    assert log_edges(1) == [] and log_edges(2) == [1]
    with pytest.raises(ValueError, match="repeat an integer edge"):
        log_edges(20, 1, 8)
    with pytest.raises(ValueError, match="n_x"):
        uniform_edges(320, 0)


@given(
    st.lists(st.tuples(st.integers(0, 319), st.integers(-100, 200)), min_size=1, max_size=64),
    st.sampled_from([(10, 7), (3, 7), (320, 7), (5, 4)]),
)
@settings(max_examples=40, deadline=None)
def test_batched_lookup_equals_scalar_lookup(points, shape):
    q = HybridStateMap(*shape)
    batch = q.lookup(states(*points))
    single = [int(q.lookup(states(p))) for p in points]
    assert batch.tolist() == single
    # ... and the scalar lookup is the cell whose box contains the (row-clamped) point.
    for (x, d), cell in zip(points, single):
        x0, x1, d0, d1 = q.run_boxes()[cell].tolist()
        row = min(max(d - q.d_low, 0), q.d_high - q.d_low)
        assert x0 <= x < x1 and d0 <= row < d1


# ----------------------------------------------------------------------------- splitting
def small_quantizer(n_x=4, n_d=4, num_actions=3, runs=None, max_cells=10_000) -> HybridStateMap:
    return HybridStateMap(n_x, n_d, image_width=24, d_range=(-2, 21), num_actions=num_actions, runs=runs,
                          max_cells=max_cells, d_edges=log_edges(n_d, 1, 16))  # fmt: skip


def check_partition(q: HybridStateMap, run: int = 0) -> None:
    table = q.table[run]
    count = torch.zeros_like(table)
    owner = torch.full_like(table, -1)
    for cell, (x0, x1, d0, d1) in enumerate(q.run_boxes(run).tolist()):
        assert x0 < x1 and d0 < d1
        count[x0:x1, d0:d1] += 1
        owner[x0:x1, d0:d1] = cell
    assert (count == 1).all(), "cells must cover every physical state exactly once"
    assert torch.equal(owner, table)


record_batches = st.lists(
    st.tuples(st.integers(0, 23), st.integers(-2, 21), st.integers(0, 2), st.booleans()),
    min_size=1,
    max_size=40,
)


@given(
    rounds=st.lists(st.tuples(record_batches, st.integers(0, 10_000)), min_size=1, max_size=6),
    shape=st.sampled_from([(4, 4), (1, 1), (3, 2), (24, 4)]),
)
@settings(max_examples=60, deadline=None)
def test_random_split_sequences_keep_every_invariant(rounds, shape):
    q = small_quantizer(*shape)
    table = TabularQ(q.max_cells, q.num_actions, forgive_clean=False)
    table.table.copy_(torch.randn(q.max_cells, q.num_actions, dtype=torch.float64))
    q_table = table.table
    created = 0
    for records, pick in rounds:
        phys = states(*[(x, d) for x, d, _, _ in records])
        q.record(phys, torch.tensor([a for *_, a, _ in records]), torch.tensor([f for *_, f in records]))
        cell = pick % q.num_cells
        before_boxes, before_q = q.run_boxes().clone(), q_table.clone()
        parent_box = q.run_boxes()[cell].tolist()
        result = q.split(cell)
        children = np.array(result.children, dtype=np.int64)  # the table follows as split_and_follow has it
        no = np.zeros((len(children), q.num_actions), dtype=np.bool_)
        inherit(table.array(), 0, cell, children, len(children), no, False, no, False)
        created += len(result.new_cells)
        check_partition(q)
        assert q.num_cells == q.initial_cells + created
        assert result.children[0] == cell
        assert list(result.new_cells) == list(range(q.num_cells - len(result.new_cells), q.num_cells))
        untouched = [c for c in range(before_boxes.shape[0]) if c != cell]
        assert torch.equal(q.run_boxes()[untouched], before_boxes[untouched])
        unchanged = [c for c in range(q.max_cells) if c not in result.children]
        assert torch.equal(q_table[unchanged], before_q[unchanged])
        for child in result.children:
            assert torch.equal(q_table[child], before_q[cell])  # children inherit the parent row
        # The parts tile the parent's box.
        x0, x1, d0, d1 = parent_box
        area = sum((b[1] - b[0]) * (b[3] - b[2]) for b in q.run_boxes()[list(result.children)].tolist())
        assert area == (x1 - x0) * (d1 - d0)
        # Every separable fail/succeed pair of an action ended in different cells: what
        # stays ambiguous in a part sits on a single physical state.
        for child in result.children:
            fail, succeed = q.experience(child)
            for a in range(q.num_actions):
                if fail[a].any() and succeed[a].any():
                    assert int((fail[a] | succeed[a]).sum()) == 1


def test_split_cuts_where_outcomes_change():
    q = HybridStateMap()
    # In cell 9 (x 32..63, d' 2..3), action 2 failed at x >= 40 and succeeded below.
    phys = states(*[(x, 3) for x in range(32, 48)])
    q.record(phys, torch.full((16,), 2), torch.arange(16) >= 8)
    assert q.ambiguous_actions(9).tolist() == [False, False, True, False, False]
    result = q.split(9)
    assert result.children == (9, 70)
    assert result.boxes.tolist() == [[32, 40, 34, 36], [40, 64, 34, 36]]
    assert q.lookup(states((39, 2), (40, 2), (63, 3))).tolist() == [9, 70, 70]
    assert result.clean_actions[:, 2].tolist() == [True, False]
    # Action 2 was tried in both parts; every other action in neither.
    assert result.untried_actions.tolist() == [[True, True, False, True, True]] * 2
    assert not q.ambiguous_actions(9).any() and not q.ambiguous_actions(70).any()


def test_checkerboard_needs_two_cuts_and_gets_them():
    # No single cut lowers the impurity of a 2x2 checkerboard; the split still separates it.
    q = small_quantizer(1, 1)
    q.record(states((0, 0), (1, 1), (0, 1), (1, 0)), torch.zeros(4, dtype=torch.long),
             torch.tensor([True, True, False, False]))  # fmt: skip
    result = q.split(0)
    assert len(result.children) == 4
    check_partition(q)


def test_same_state_in_both_lists_cannot_be_split():
    q = small_quantizer()
    q.record(states((1, 0), (1, 0)), torch.tensor([1, 1]), torch.tensor([True, False]))
    assert q.split(0).children == (0,)
    assert q.num_cells == q.initial_cells


def test_unambiguous_cells_do_not_split():
    q = small_quantizer()
    q.record(states((1, 0), (2, 0)), torch.tensor([0, 1]), torch.tensor([True, False]))
    assert q.split(0).children == (0,)


def test_split_errors():
    q = small_quantizer()
    with pytest.raises(ValueError, match="cell must be an id"):
        q.split(q.num_cells)
    tight = HybridStateMap(1, 1, image_width=4, d_range=(0, 3), max_cells=1)
    tight.record(states((0, 0), (3, 3)), torch.tensor([0, 0]), torch.tensor([True, False]))
    with pytest.raises(MapFullError, match="max_cells"):
        tight.split(0)
    assert tight.num_cells == 1 and (tight.table == 0).all()  # a refused split changes nothing


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_x=0), "n_x"),
        (dict(n_x=321), "n_x"),
        (dict(n_d=0), "n_d"),
        (dict(d_edges=[4, 2, 8, 16, 32, 64]), "increase"),
        (dict(d_edges=[1, 2]), "d_edges must be 6 ints"),
        (dict(d_range=(5, 2)), "d_range"),
        (dict(d_range=(1, 20)), "inside d_range"),
        (dict(max_cells=10), "max_cells"),
        (dict(num_actions=0), "num_actions"),
    ],
)
def test_bad_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HybridStateMap(**kwargs)
    with pytest.raises(ValueError, match=match):
        HybridStateQuantizer(**kwargs)


def test_bad_lookups_and_records():
    q = HybridStateMap()
    with pytest.raises(TypeError, match="integer tensor"):
        q.lookup(torch.tensor([[1.5, 2.0]]))
    with pytest.raises(ValueError, match="last dimension of 2"):
        q.lookup(torch.tensor([[1, 2, 3]]))
    with pytest.raises(ValueError, match=r"x_left must lie in \[0, 319\]"):
        q.lookup(states((320, 4)))
    with pytest.raises(ValueError, match="one action and one failed flag"):
        q.record(states((1, 2), (3, 4)), torch.tensor([0]), torch.tensor([True, False]))
    with pytest.raises(ValueError, match="action must lie"):
        q.record(states((1, 2)), torch.tensor([5]), torch.tensor([True]))


# ----------------------------------------------------------------------------- TorchRL
def split_some(q, env_batch: TensorDict) -> int:
    """Records an arbitrary fail/succeed pattern on visited states and splits every cell."""
    phys = env_batch["physical_state"].reshape(-1, 2)
    failed = (phys[:, 0] % 2 == 0)
    q.record(phys, torch.zeros(phys.shape[0], dtype=torch.long), failed)
    for cell in range(q.num_cells):
        q.split(cell)
    return q.num_cells - q.initial_cells


def test_the_quantizer_reads_width_and_actions_from_its_env():
    q = HybridStateQuantizer()
    env = TransformedEnv(StereoNavEnv(seed=0, image_width=160, forward_inches=(6.0, 12.0)), q)
    assert (q.image_width, q.num_actions, q.map.x_edges[-1]) == (160, 4, 160)
    check_env_specs(env)
    with pytest.raises(ValueError, match="image_width is 320 but its env has 160"):
        TransformedEnv(StereoNavEnv(seed=0, image_width=160), HybridStateQuantizer(image_width=320, num_actions=5))


def test_a_cloned_quantizer_splits_independently():
    q = HybridStateQuantizer()
    data = StereoNavEnv(batch_size=[32], seed=2).rollout(20, break_when_any_done=False)
    copy = q.clone()
    assert split_some(copy, data) > 0
    assert q.num_cells == 70 and not q.map.fail.any() and not q.map.succeed.any()
    grid = every_physical_state(q)
    assert torch.equal(q.lookup(grid), HybridStateMap().lookup(grid))
    again = copy.clone()
    assert torch.equal(again.lookup(grid), copy.lookup(grid)) and again.map.table.data_ptr() != copy.map.table.data_ptr()


def test_run_r_of_a_map_of_runs_is_the_map_alone():
    """Each run's cells, lists and splits are its own: run r fed some records equals a map fed
    the same records alone."""
    generator = torch.Generator().manual_seed(0)
    runs = small_quantizer(runs=3)
    alone = [small_quantizer() for _ in range(3)]
    for _ in range(4):
        phys = torch.stack((torch.randint(0, 24, (3, 30), generator=generator),
                            torch.randint(-2, 22, (3, 30), generator=generator)), -1)  # fmt: skip
        action = torch.randint(0, 3, (3, 30), generator=generator)
        failed = torch.rand(3, 30, generator=generator) < 0.4
        mask = torch.rand(3, 30, generator=generator) < 0.8
        runs.record(phys, action, failed, mask)
        for r, q in enumerate(alone):
            q.record(phys[r][mask[r]], action[r][mask[r]], failed[r][mask[r]])
        for r, q in enumerate(alone):
            for cell in range(q.num_cells):
                assert runs.split(cell, r).children == q.split(cell).children
    grid = every_physical_state(alone[0])
    for r, q in enumerate(alone):
        assert runs.num_cells[r] == q.num_cells
        assert torch.equal(runs.lookup(grid.expand(3, -1, -1))[r], q.lookup(grid))
        assert torch.equal(runs.fail[r], q.fail[0]) and torch.equal(runs._counts[r], q._counts[0])
    with pytest.raises(ValueError, match="leading dimension of 3"):
        runs.lookup(states((1, 1)))


def test_a_full_map_refuses_splits_and_the_trigger_counts_them(caplog):
    q = small_quantizer(1, 1, max_cells=2)
    trigger = SplitTrigger(q, loop_window=None)
    q.record(states((0, 0), (5, 5), (10, 10), (20, 20)), torch.zeros(4, dtype=torch.long),
             torch.tensor([True, False, True, False]))  # fmt: skip
    with caplog.at_level("WARNING"):
        assert trigger.split(torch.tensor([[0, 0]])) == [] and trigger.split(torch.tensor([[0, 0]])) == []
    assert q.num_cells == 1 and trigger.refused.tolist() == [2]
    assert sum("map is full" in r.message for r in caplog.records) == 1  # logged once


def test_transformed_env_specs_before_and_after_splits():
    q = HybridStateQuantizer()
    env = TransformedEnv(StereoNavEnv(batch_size=[8], seed=0), q)
    check_env_specs(env)
    td = env.rollout(20, break_when_any_done=False)
    assert (td["state_index"] == q.lookup(td["physical_state"])).all()
    assert split_some(q, td) > 0
    check_env_specs(env)
    td = env.rollout(10, break_when_any_done=False)
    assert (td["next", "state_index"] == q.lookup(td["next", "physical_state"])).all()
    assert int(td["next", "state_index"].max()) < q.num_cells


def test_in_compose_and_on_the_outer_serial_env():
    check_env_specs(TransformedEnv(StereoNavEnv(batch_size=[2], seed=0), Compose(StepCounter(), HybridStateQuantizer())))
    q = HybridStateQuantizer()
    # Without buffers (docs/torchrl.md): TorchRL 0.14's buffered batched resets drop state-only keys.
    env = TransformedEnv(SerialEnv(2, functools.partial(StereoNavEnv, seed=0), use_buffers=False),
                         Compose(StepCounter(), q))  # fmt: skip
    check_env_specs(env)
    td = env.rollout(6)
    assert td["state_index"].shape == (2, 6)
    assert (td["next", "state_index"] == q.lookup(td["next", "physical_state"])).all()


def test_standalone_and_replay_buffer():
    q = HybridStateQuantizer()
    data = StereoNavEnv(batch_size=[16], seed=1).rollout(5, break_when_any_done=False)
    out = q(data.clone())
    assert (out["state_index"] == q.lookup(data["physical_state"])).all()
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100), transform=q, batch_size=8)
    buffer.extend(data.reshape(-1).exclude("next"))
    sample = buffer.sample()
    assert (sample["state_index"] == q.lookup(sample["physical_state"])).all()


# ----------------------------------------------------------------------------- state
def every_physical_state(q) -> torch.Tensor:
    xs, ds = torch.meshgrid(
        torch.arange(q.image_width), torch.arange(q.d_low - 3, q.d_high + 4), indexing="ij"
    )
    return torch.stack((xs.flatten(), ds.flatten()), -1)


def test_state_dict_round_trip_through_a_weights_only_file():
    q = HybridStateQuantizer()
    data = StereoNavEnv(batch_size=[32], seed=2).rollout(20, break_when_any_done=False)
    assert split_some(q, data) > 0
    buffer = io.BytesIO()
    torch.save(q.state_dict(), buffer)
    buffer.seek(0)
    fresh = HybridStateQuantizer()
    fresh.load_state_dict(torch.load(buffer, weights_only=True))
    grid = every_physical_state(q)
    assert torch.equal(fresh.lookup(grid), q.lookup(grid))
    assert fresh.num_cells == q.num_cells
    assert torch.equal(fresh.map.parents, q.map.parents) and torch.equal(fresh.map.fail, q.map.fail)
    assert torch.equal(fresh.map.succeed, q.map.succeed)
    # The loaded map keeps splitting like the original.
    assert fresh.split(0).children == q.split(0).children


def test_corrupted_or_mismatched_state_dicts_are_refused():
    q = HybridStateMap()
    good = q.state_dict()
    bad = dict(good, table=good["table"].clone())
    bad["table"][0, 0, 0] = 5  # no longer what the boxes say
    with pytest.raises(ValueError, match="do not partition"):
        HybridStateMap().load_state_dict(bad)
    with pytest.raises(ValueError, match="table must be a torch.int64 tensor of shape"):
        HybridStateMap(image_width=200).load_state_dict(good)
    overlapping = dict(good, boxes=good["boxes"].clone())
    overlapping["boxes"][0, 1] = overlapping["boxes"][0, 0]
    with pytest.raises(ValueError, match="corrupted"):
        HybridStateMap().load_state_dict(overlapping)
    with pytest.raises(ValueError, match="lacks"):
        HybridStateMap().load_state_dict({k: v for k, v in good.items() if k != "boxes"})


# ----------------------------------------------------------------------------- count-based splits
def test_halving_cuts_across_the_longer_side():
    cells = HybridStateMap(10, 7)
    # Cell 9 spans x 32..64 (32 px) and d' rows 34..36 (2 values): cut in x.
    result = cells.split(9, halve=True)
    assert result.children == (9, 70) and result.boxes.tolist() == [[32, 48, 34, 36], [48, 64, 34, 36]]
    # Then a 16 x 2 cell, and so on down to x 32..34 (2 px) x 2 rows: a tie cuts x again.
    for _ in range(3):
        cells.split(9, halve=True)
    assert cells.boxes[0, 9].tolist() == [32, 34, 34, 36]
    assert cells.split(9, halve=True).boxes.tolist() == [[32, 33, 34, 36], [33, 34, 34, 36]]
    result = cells.split(9, halve=True)  # 1 px x 2 rows: cut in d'
    assert result.boxes.tolist() == [[32, 33, 34, 35], [32, 33, 35, 36]]
    assert cells.split(9, halve=True).children == (9,)  # 1 x 1: nothing to halve
    lookup = cells.table[0]
    assert lookup[32, 34].item() == 9 and lookup[33, 34].item() != 9 and lookup[32, 35].item() != 9


def test_count_based_trigger_halves_a_cell_after_n_steps():
    cells = HybridStateMap(10, 7)
    trigger = SplitTrigger(cells, loop_window=None, split_visits=3)

    def step(action=2):  # one robot at cell 9, a reward of 0: no paper trigger either way
        return TensorDict({"physical_state": torch.tensor([[40, 3]]), "state_index": torch.tensor([9]),
                           "action": torch.tensor([action]), "ambiguous": torch.tensor([True]),
                           "next": {"reward": torch.tensor([[0.0]]), "done": torch.tensor([[False]])}}, [1])  # fmt: skip

    assert [trigger.observe(step()).tolist() for _ in range(3)] == [[], [], [[0, 9]]]
    assert trigger.ambiguous_triggers.tolist() == [3]  # counted, but only the counts split
    (result,) = trigger.split(torch.tensor([[0, 9]]))
    assert result.children == (9, 70) and trigger.visits[0, 9].item() == 0 and trigger.visits[0, 70].item() == 0
    state = trigger.state_dict()
    twin = SplitTrigger(HybridStateMap(10, 7), loop_window=None, split_visits=3)
    twin.load_state_dict(state)
    assert torch.equal(twin.visits, trigger.visits)
    with pytest.raises(ValueError, match="'visits'"):
        SplitTrigger(HybridStateMap(10, 7), loop_window=None).load_state_dict(state)
    with pytest.raises(ValueError, match="split_visits"):
        SplitTrigger(cells, split_visits=0)
