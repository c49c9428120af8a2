"""Makes ``benchmarks`` importable from the tests (it is not part of the package), fills
numba's on-disk JIT cache before the first test, and sets up the test processes.

Many tests start processes (recipes, collectors, ``ParallelEnv`` workers, Ray, and the
pytest-xdist workers that run the tests: ``-n logical`` in pyproject.toml: one per CPU): with an empty cache
(a fresh clone) each of them would compile the kernels again, at the same time. Compiled once
here, in the first process (xdist's controller, before it starts its workers), they load from
the cache everywhere.

Each xdist worker runs torch on one thread: with one worker per core, torch's own thread pool
per worker only oversubscribes the cores (the suite took 121 s with 2 workers at torch's
default, 75 s with one thread each, 98 s serially; 2-core CPU).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _worker(config) -> bool:
    return hasattr(config, "workerinput")  # an xdist worker


def _controller(config) -> bool:
    return not _worker(config) and bool(getattr(config.option, "numprocesses", None))  # runs no tests


def pytest_sessionstart(session):
    if _worker(session.config):
        return  # the controller filled the cache before it started the workers
    from torchrl_stereonav import StereoNavEnv
    from torchrl_stereonav.config import PRESETS
    from torchrl_stereonav.training import OnlineTrainer, evaluate, evaluation_starts

    # The kernels' variants (numba compiles one per type of their None-or-True arguments):
    # the paper's (list cuts), best's (count-based halving, compiled without the cuts) and
    # the experiments' code (any option of SplitTrigger.experiments or the untried bonus
    # compiles all of it). The few tests of halving with an experiment compile theirs in
    # a worker (compiling it here too made the suite no faster: 2 min 21 s against 2 min 18 s).
    experiments = PRESETS["paper"].replace(shared_d_cuts=True, untried_bonus=1.0)
    for agent in (PRESETS["paper"], PRESETS["best"], experiments):
        for fused in (True, False):  # the fused loop, and every adapter's kernel
            env = StereoNavEnv(batch_size=[2, 1], seed=[0, 1], max_episode_steps=20)
            trainer = OnlineTrainer(env, agent)
            trainer.run(episodes=1, fused=fused)
    config = trainer.base_env.config
    starts = evaluation_starts(config, 2)
    evaluate(config, trainer.quantizer, trainer.q, starts, oracle_steps=None)


def pytest_configure(config):
    if _worker(config):
        import torch

        torch.set_num_threads(1)
    if _controller(config):
        return
    # Worker processes (ParallelEnv, collectors) start from a fork server that has imported
    # the package once, instead of each importing torch, torchrl and the package anew
    # (about 8 s a process on 2 cores). They are still started from pickled arguments, as
    # with TorchRL's default "spawn", so what pickles is tested the same way.
    import multiprocessing

    import multiprocessing.forkserver

    multiprocessing.set_forkserver_preload(["torch", "torchrl", "torchrl_stereonav", "torchrl_stereonav.training"])
    multiprocessing.set_start_method("forkserver", force=True)
    # Started now, the server imports those (about 5 s) while the tests are collected and
    # the first ones run, not when the first worker is asked for (in each xdist worker too:
    # 67 s for the suite against 72 s when a worker starts its server at first use).
    multiprocessing.forkserver.ensure_running()
