"""The fused training loop: the TorchRL pipeline's results, at any chunk size, batch or stop."""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path

import pytest
import torch

from helpers import OPTIONS, assert_same_state, same_records
from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.config import PRESETS, AgentConfig
from torchrl_stereonav.training import OnlineTrainer, evaluate, evaluation_starts, load_checkpoint, save_checkpoint


def trainer(batch, seeds, **agent) -> OnlineTrainer:
    return OnlineTrainer(StereoNavEnv(batch_size=batch, seed=seeds, max_episode_steps=60), AgentConfig(**agent))


# Every option with one robot a run and with two.
@pytest.mark.parametrize("agent, robots", [(a, r) for a in OPTIONS for r in (1, 2)])
def test_the_fused_loop_equals_the_torchrl_pipeline_for_every_option(agent, robots):
    """R = 4 runs through the kernels' loop (chunks of 7 steps) and through
    ``TransformedEnv`` + ``TensorDictSequential(TabularQ, PaperExploration)`` +
    ``WatkinsQLambda.update`` + ``SplitTrigger``, one TorchRL step at a time: the same
    tables, maps, traces, streams, env states, pending steps and records, bit for bit."""
    seeds = [3, 0, 7, 1]
    fused, stepped = trainer([4, robots], seeds, **agent), trainer([4, robots], seeds, **agent)
    fused_records = fused.run(episodes=4, chunk=7)
    stepped_records = stepped.run(episodes=4, fused=False)
    assert same_records(fused_records, stepped_records) and len(fused_records) >= 16
    assert_same_state(fused.state_dict(), stepped.state_dict())
    # and the two go on from each other's state: a pipeline step after fused chunks
    more_fused, more_stepped = fused.run(episodes=1, fused=False), stepped.run(episodes=1, chunk=3)
    assert same_records(more_fused, more_stepped)
    assert_same_state(fused.state_dict(), stepped.state_dict())


def test_any_chunk_size_gives_the_same_run():
    runs = [trainer([3, 2], [5, 6, 7], **PRESETS["paper"].__dict__) for _ in range(3)]
    records = [t.run(episodes=12, chunk=chunk) for t, chunk in zip(runs, (1, 13, None))]
    assert same_records(records[0], records[1]) and same_records(records[0], records[2])
    assert_same_state(runs[0].state_dict(), runs[1].state_dict())
    assert_same_state(runs[0].state_dict(), runs[2].state_dict())
    assert runs[0].quantizer.num_cells != [70] * 3  # the runs split


@pytest.mark.parametrize("robots", [1, 2])
def test_any_thread_count_gives_the_same_runs(robots):
    """Groups of runs stepped in threads: every run, record order, map, table, trace and
    stream as one kernel call over all runs gives (threads 1 to 5 over 4 runs, 3 cuts)."""
    runs = [trainer([4, robots], [3, 0, 7, 1], **PRESETS["paper"].__dict__) for _ in range(4)]
    records = [t.run(episodes=9, chunk=11, threads=threads) for t, threads in zip(runs, (1, 2, 3, 5))]
    assert len(records[0]) == 36 and all(same_records(r, records[0]) for r in records[1:])
    run_order = records[0]["run"].tolist()
    assert run_order != sorted(run_order)  # interleaved, in step order
    for t in runs[1:]:
        assert_same_state(t.state_dict(), runs[0].state_dict())
    assert runs[0].quantizer.num_cells != [70] * 4  # the runs split


def test_a_thread_count_is_checked():
    with pytest.raises(ValueError, match="threads must be an int >= 1"):
        trainer([2, 1], [0, 1]).run(episodes=1, threads=0)


def test_stopped_mid_run_checkpointed_and_resumed_equals_uninterrupted(tmp_path):
    straight = trainer([2, 2], [0, 1])
    straight_records = straight.run(episodes=10, chunk=5)
    cut = trainer([2, 2], [0, 1])
    chunks = [0]

    def stop() -> bool:  # asked before every chunk: stop after the third
        chunks[0] += 1
        return chunks[0] > 3

    first = cut.run(episodes=10, chunk=5, stop=stop)
    assert cut.episodes != [10, 10] and len(first) < len(straight_records)
    save_checkpoint(cut, tmp_path / "cut.pt")
    resumed = trainer([2, 2], [0, 1])
    load_checkpoint(resumed, tmp_path / "cut.pt")
    second = resumed.run(episodes=0, chunk=9)  # the goal stays: finish it
    assert same_records(torch.cat([first, second]), straight_records)
    assert_same_state(resumed.state_dict(), straight.state_dict())


def test_robots_sharing_a_table_take_turns_and_stay_finite():
    """The paper preset with 16 robots on one table: finite values, and the greedy tests
    catch most starts (summing 16 simultaneous updates diverged to NaN)."""
    shared = OnlineTrainer(StereoNavEnv(batch_size=[16], seed=0), PRESETS["paper"])
    shared.run(episodes=300)
    assert bool(torch.isfinite(shared.q.table).all()) and float(shared.q.table.abs().max()) < 1e4  # no blow-up
    config = shared.base_env.config
    tests = evaluate(config, shared.quantizer, shared.q, evaluation_starts(config, 50, seed=7))
    assert tests["success_rate"] >= 0.5


@pytest.mark.parametrize("fused, threads", [(True, 1), (True, 2), (False, None)])
def test_a_non_finite_value_raises_naming_the_run_cell_and_update(fused, threads):
    t = OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[0, 1]), PRESETS["paper"])
    t.q.table.data[1] = math.inf  # run 1's table
    with pytest.raises(FloatingPointError, match=r"run 1, cell \d+, action \d at update 1\b"):
        t.run(episodes=2, fused=fused, threads=threads)


def test_kernel_caches_are_stamped_with_every_kernel_file(tmp_path):
    """numba stamps a cached function with its own file only, so a cached train_chunk kept
    an old statemap kernel after statemap.py changed. The core's locators stamp every kernel
    with all kernel files: a change to any one of them (here a copy of statemap.py) changes
    the stamp, and so recompiles train_chunk too; functions elsewhere keep numba's own."""
    import shutil

    import numba

    from torchrl_stereonav import core
    from torchrl_stereonav.core import loop, statemap

    locator = loop._train_chunk._cache._impl.locator
    assert isinstance(locator, core._WholeCoreStamp) and locator.get_source_stamp() == core.core_stamp()
    copy = tmp_path / "core"
    copy.mkdir()
    for name in ("loop.py", "statemap.py"):
        shutil.copy(Path(core.__file__).parent / name, copy / name)
    before = core.core_stamp(str(copy))
    (copy / "statemap.py").write_text(Path(statemap.__file__).read_text() + "\n# an edit\n")
    assert core.core_stamp(str(copy)) != before and (copy / "loop.py").read_bytes() == Path(loop.__file__).read_bytes()
    module = tmp_path / "elsewhere.py"
    module.write_text("import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x\n")
    spec = importlib.util.spec_from_file_location("elsewhere", module)
    elsewhere = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(elsewhere)
    assert not isinstance(elsewhere.f._cache._impl.locator, core._WholeCoreStamp)
    assert isinstance(elsewhere.f, numba.core.registry.CPUDispatcher)


def test_every_kernel_saves_and_loads_its_cache_files_under_a_lock(tmp_path):
    """numba's cache save is an unlocked read-modify-write of the kernel's index (numba issue
    #10128): two processes compiling two variants of one kernel could leave an entry naming
    the other's data file. Every kernel of the core is on the locked cache file, and a save
    waits while another holder has the folder's lock; a kernel elsewhere keeps numba's own."""
    import threading

    import fcntl
    import numba
    from numba.core import caching

    from torchrl_stereonav import core
    from torchrl_stereonav.core import loop, physics, rng, statemap, tabular

    kernels = [v for m in (loop, physics, rng, statemap, tabular) for v in vars(m).values()
               if isinstance(v, numba.core.registry.CPUDispatcher) and v.__module__ == m.__name__]  # fmt: skip
    assert len(kernels) > 60 and loop._train_chunk in kernels and statemap.split_cell in kernels
    assert all(isinstance(k._cache._cache_file, core._LockedIndexDataCacheFile) for k in kernels)
    plain_class = getattr(caching, "IndexDataCacheFile", None) or getattr(caching, "_IndexDataCacheFile")
    files = core._LockedIndexDataCacheFile(plain_class(str(tmp_path), "kernel", "stamp"))
    holder = os.open(tmp_path / core.LOCK_NAME, os.O_RDWR | os.O_CREAT)
    fcntl.flock(holder, fcntl.LOCK_EX)  # another process compiling
    saving = threading.Thread(target=files.save, args=(("sig", "target"), b"compiled"))
    saving.start()
    saving.join(0.3)
    assert saving.is_alive() and not (tmp_path / "kernel.nbi").exists()  # it waits for the lock
    os.close(holder)
    saving.join(10)
    assert not saving.is_alive() and files.load(("sig", "target")) == b"compiled"
    assert files.load(("other", "target")) is None
    missing = core._LockedIndexDataCacheFile(plain_class(str(tmp_path / "not_made"), "kernel", "stamp"))
    assert missing.load(("sig", "target")) is None and not (tmp_path / "not_made").exists()  # no folder: no lock
    module = tmp_path / "elsewhere_locked.py"
    module.write_text("import numba\n\n@numba.njit(cache=True)\ndef f(x):\n    return x\n")
    spec = importlib.util.spec_from_file_location("elsewhere_locked", module)
    elsewhere = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(elsewhere)
    core.lock_caches(vars(elsewhere))
    assert type(elsewhere.f._cache._cache_file) is plain_class
