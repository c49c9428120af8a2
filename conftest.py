"""Makes ``benchmarks`` importable from the tests (it is not part of the package), fills
numba's on-disk JIT cache before the first test, sets up the test processes, and seeds torch before every test.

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

import pytest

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
    # the paper's (list cuts) and best's (count-based halving, compiled without the cuts).
    for agent in (PRESETS["paper"], PRESETS["best"]):
        for fused in (True, False):  # the fused loop, and every adapter's kernel
            env = StereoNavEnv(batch_size=[2, 1], seed=[0, 1], max_episode_steps=20)
            trainer = OnlineTrainer(env, agent)
            trainer.run(episodes=1, fused=fused)
    config = trainer.base_env.config
    starts = evaluation_starts(config, 2)
    evaluate(config, trainer.quantizer, trainer.q, starts, oracle_steps=None)


@pytest.fixture(autouse=True)
def _torch_seeded():
    """Every test starts from the same torch RNG state, whichever worker runs it and after
    whichever tests: random actions (``env.rollout`` without a policy, ``spec.rand()``) draw
    from torch's global generator, so a test's rollout would otherwise depend on the order
    pytest-xdist happened to give it."""
    import torch

    torch.manual_seed(0)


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


# The slow tests: ``python -m pytest -m "not slow"`` runs the rest, the edit-test loop's
# subset. Slow: the recipes, benchmarks, sweeps, property tests and every-option grids
# (whole modules), and the tests over about 0.3 s warm elsewhere (processes, long learning
# runs, brute-force searches, plots, help texts).
SLOW_MODULES = {"test_benchmarks", "test_fused", "test_hardening_recipes", "test_properties", "test_recipes",
                "test_sweep"}  # fmt: skip
SLOW_TESTS = {
    "test_runs_split_apart_and_joined_continue_as_one_batch", "test_brute_force_no_shorter_plan_exists",
    "test_batched_envs_carry_the_episode_state_under_a_collector",
    "test_one_step_batches_give_exactly_the_own_loops_tables_maps_and_traces",
    "test_numpy_reference_matches_the_env", "test_collector_qlambda_recipe_agrees_with_the_own_loop_over_eight_seeds",
    "test_resume_equals_uninterrupted_for_every_option", "test_tampered_checkpoints_are_refused_and_change_nothing",
    "test_blocks_at_the_network_resolution_are_the_full_render_downsampled", "test_random_starts_are_all_solvable",
    "test_pixels_agree_exactly_with_x_left_and_x_right", "test_random_split_sequences_keep_every_invariant",
    "test_the_snippet_runs_without_warnings", "test_converges_to_q_star_on_a_deterministic_chain",
    "test_a_search_over_its_memory_budget_is_split_and_a_single_start_over_it_reports_minus_one",
    "test_ppo_resume_mid_run_gives_the_uninterrupted_run", "test_detector_equals_the_analytic_columns_on_clean_renders",
    "test_a_seed_in_a_batch_learns_what_it_learns_alone", "test_resume_mid_run_gives_the_uninterrupted_run",
    "test_collector_workers_follow_the_learners_splits", "test_a_ppo_seed_in_a_batch_learns_what_it_learns_alone",
    "test_a_parallel_env_of_a_lambda_over_an_env_steps_as_that_env", "test_run_of_a_batch_equals_the_same_seed_alone",
    "test_a_multi_process_collector_runs_the_table_policy", "test_learning_from_pixels_equals_learning_from_analytic_features",
    "test_check_env_specs", "test_pipeline_from_pixels_gives_the_same_states_as_analytic_features",
"test_the_iqm_and_the_quantile_are_scipys",
    "test_envs_copy_at_every_batch_shape_and_the_copies_step_as_the_original", "test_loggers_come_from_torchrl_get_logger",
    "test_every_option_shows_help_text_and_a_default", "test_unambiguous_cells_do_not_split",
    "test_replaying_the_tests_actions_retraces_the_tests_and_the_oracles_plans",
    "test_library_modules_import_nothing_from_the_cli", "test_greedy_tests_in_the_kernel_equal_a_step_by_step_torchrl_loop",
    "test_following_the_oracle_catches_in_exactly_its_step_count", "test_joined_checkpoints_name_the_file_that_does_not_join",
    "test_state_map_solid_initial_and_dashed_split_cells", "test_a_qlambda_seed_in_a_batch_learns_what_it_learns_alone",
    "test_qlambda_resume_mid_run_gives_the_uninterrupted_run",
    "test_a_prioritized_seed_in_a_batch_learns_what_it_learns_alone_and_resumes",
}  # fmt: skip


def pytest_collection_modifyitems(config, items):
    for item in items:  # tests/test_suite.py checks that every name above exists
        module = item.module.__name__.rsplit(".", 1)[-1] if getattr(item, "module", None) else ""
        if module in SLOW_MODULES or getattr(item, "originalname", item.name) in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
