"""Envs, transforms and modules pickle, deep-copy and round-trip through torch.save, and the copy
behaves as the original (the env's state is NumPy arrays, its randomness counter-based)."""

from __future__ import annotations

import copy
import io
import pickle

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import TransformedEnv

from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.tabular import PaperExploration, TabularQ
from torchrl_stereonav.transforms import HybridStateQuantizer, StateIndexRelookup


def round_trips(thing):
    buffer = io.BytesIO()
    torch.save(thing, buffer)
    buffer.seek(0)
    return [pickle.loads(pickle.dumps(thing)), copy.deepcopy(thing), torch.load(buffer, weights_only=False)]


@pytest.mark.parametrize("batch", [(), (1,), (2, 1)])
def test_envs_copy_at_every_batch_shape_and_the_copies_step_as_the_original(batch):
    env = TransformedEnv(StereoNavEnv(batch_size=batch, seed=[3, 4] if len(batch) == 2 else 3),
                         HybridStateQuantizer(10, 7, runs=2 if len(batch) == 2 else None))  # fmt: skip
    env.reset()
    copies = round_trips(env)
    for copied in copies:
        mine, theirs = env.base_env.sim_state(), copied.base_env.sim_state()
        assert all(torch.equal(mine[k], theirs[k]) for k in mine)
    actions = torch.randint(0, 5, (6, *batch), generator=torch.Generator().manual_seed(0))
    tds = [e.reset() for e in (env, *copies)]  # the same next draws
    for step in actions:
        outs = [e.step(td.set("action", step.clone()))["next"] for e, td in zip((env, *copies), tds)]
        for other in outs[1:]:
            for key in ("physical_state", "state_index", "reward", "lost"):
                assert torch.equal(other[key], outs[0][key]), key
        tds = [o.exclude("reward", "done", "terminated", "truncated") for o in outs]


def test_copied_envs_draw_the_same_starts_and_steps():
    env = StereoNavEnv(batch_size=[3], seed=5)
    env.reset()
    twin = pickle.loads(pickle.dumps(env))
    for _ in range(5):
        a, b = env.reset(), twin.reset()
        assert torch.equal(a["start_pose"], b["start_pose"])
        action = torch.tensor([2, 0, 4])
        sa, sb = env.step(a.set("action", action)), twin.step(b.set("action", action))
        assert torch.equal(sa["next", "physical_state"], sb["next", "physical_state"])


def test_modules_and_a_relookup_buffer_copy():
    quantizer = HybridStateQuantizer(10, 7)
    rule = PaperExploration(seed=7)
    table = TabularQ(4096, 5)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10), batch_size=1, transform=StateIndexRelookup(quantizer))
    step = TensorDict({"physical_state": torch.tensor([[45, 3]]), "state_index": torch.tensor([0])}, [1])
    buffer.extend(step)
    values = TensorDict({"action_value": torch.zeros(4, 5, dtype=torch.float64)}, [4])
    for copied_rule in round_trips(rule):
        assert torch.equal(copied_rule(values.clone())["action"], PaperExploration(seed=7)(values.clone())["action"])
    for copied in round_trips(quantizer):
        assert copied.lookup(torch.tensor([[45, 3]])).tolist() == [9]
    for copied in round_trips(table):
        assert torch.equal(copied.table, table.table)
    for copied in [pickle.loads(pickle.dumps(buffer))]:
        assert int(copied.sample()["state_index"]) == 9


def test_a_parallel_env_of_a_lambda_over_an_env_steps_as_that_env():
    from torchrl.envs import ParallelEnv

    def make():
        return TransformedEnv(StereoNavEnv(seed=11), HybridStateQuantizer(10, 7))

    env = make()
    parallel = ParallelEnv(2, lambda: env)  # the captured env is cloudpickled to each worker
    try:
        parallel.set_seed(5)
        out = parallel.rollout(8, break_when_any_done=False)
    finally:
        parallel.close()
    twins, seed = [], 5
    for _ in range(2):  # TorchRL seeds worker i + 1 with what worker i's set_seed returns
        twin = make()
        seed = twin.set_seed(seed)
        twins.append(twin.reset())
    assert out.batch_size == (2, 8)
    for worker, twin in enumerate(twins):
        assert torch.equal(out[worker, 0]["physical_state"], twin["physical_state"])
        assert torch.equal(out[worker, 0]["state_index"], twin["state_index"])
    assert (out["next", "state_index"] < 70).all()
