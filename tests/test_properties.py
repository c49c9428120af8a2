"""Property tests over configs: every config the validators accept trains, tests, checkpoints
and resumes with finite values; every config they refuse is refused naming its field.

Whole configs are drawn mostly inside the validators' ranges and combined freely, so that
the cross-field rules (a width up to the baseline, a catch zone against the lens, a target
at the arena's edge, rare starts) are met on both sides; single fields are pushed past
their bounds (``PAST``). The example budgets are fixed (``derandomize``: the same examples
every run, so CI is reproducible): 2 x 30 whole configs through the pipeline, 150 fields
past their bounds and 30 width equivalences. A longer run draws more, and other, examples:
``STEREONAV_PROPERTY_EXAMPLES=500 python -m pytest tests/test_properties.py``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from pathlib import Path

import hypothesis.strategies as st
import torch
from hypothesis import HealthCheck, given, settings
import pytest

from helpers import same_records
from torchrl_stereonav import StereoNavConfig, StereoNavEnv
from torchrl_stereonav.config import AgentConfig
from torchrl_stereonav.oracle import plan
from torchrl_stereonav.training import OnlineTrainer, evaluate, evaluation_starts
from torchrl_stereonav.training.checkpoint import save_checkpoint, trainer_from_checkpoint

ENV_FIELDS = {f.name for f in dataclasses.fields(StereoNavConfig) if f.init}
AGENT_FIELDS = {f.name for f in dataclasses.fields(AgentConfig)}
EXAMPLES = int(os.environ.get("STEREONAV_PROPERTY_EXAMPLES", "30"))
BUDGET = settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES == 30, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])  # fmt: skip


def reals(low: float, high: float) -> st.SearchStrategy[float]:
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


@st.composite
def env_fields(draw) -> dict:
    """StereoNavConfig fields, mostly inside the validators' ranges and combined freely (so
    that the cross-field rules are met on both sides), every number finite."""
    arena = draw(st.one_of(st.just(4.0), reals(0.5, 8.0)))
    baseline = draw(st.one_of(st.just(0.08), reals(0.03, 0.2)))
    catch_min = draw(st.one_of(st.just(0.1), reals(0.0, 0.2)))
    fields = {
        "arena_size": arena,
        "baseline": baseline,
        "target_width": baseline * draw(reals(0.01, 0.999)),  # across (0, b), up to the baseline
        "target_height": draw(st.one_of(st.just(0.15), reals(0.01, 0.5))),
        "image_width": draw(st.sampled_from([40, 64, 160, 320, 640])),
        "image_height": draw(st.sampled_from([6, 60, 120, 240, 480])),
        "hfov_deg": draw(st.one_of(st.just(60.0), reals(10.0, 150.0))),
        "camera_height": draw(st.one_of(st.just(0.1), reals(0.0, 0.5))),
        "turn_deg": draw(st.one_of(st.just(3.0), reals(1.0, 30.0))),
        "forward_inches": tuple(draw(st.lists(reals(2.0, 36.0), min_size=1, max_size=4))),
        "catch_min_distance": catch_min,
        "catch_max_distance": catch_min + draw(st.one_of(st.just(0.2), reals(0.02, 0.5))),
        "catch_half_width": draw(st.one_of(st.just(0.05), reals(0.01, 0.2))),
        "max_episode_steps": draw(st.integers(1, 30)),
        "random_target": draw(st.booleans()),
        "target_margin": draw(st.one_of(st.just(0.5), reals(0.0, 0.49))) * arena / 4,
        "column_features": draw(st.booleans()),
        "float_observation": draw(st.booleans()),
        # anywhere in the arena, its edges included
        "target_position": (arena * draw(reals(0.0, 1.0)), arena * draw(reals(0.0, 1.0))),
    }
    if draw(st.booleans()):
        rows = draw(st.sampled_from([1, 2, 3, 6]))
        fields["pixel_block"] = (rows, draw(st.sampled_from([1, 2, 4, 8])))
    return fields


@st.composite
def agent_fields(draw) -> dict:
    """AgentConfig fields users choose between, inside the validators' ranges."""
    n_x, n_d = draw(st.integers(1, 16)), draw(st.integers(1, 9))
    return {
        "n_x": n_x,
        "n_d": n_d,
        "alpha": draw(reals(1e-3, 1.0)),
        "gamma": draw(reals(0.0, 1.0)),
        "lam": draw(reals(0.0, 1.0)),
        "greedy_prob": draw(reals(0.0, 1.0)),
        "trace": draw(st.sampled_from(["accumulating", "replacing", "replacing_clear"])),
        "lost_credit": draw(st.sampled_from(["traces", "pair"])),
        "loop_window": draw(st.one_of(st.none(), st.integers(2, 6))),
        "split": draw(st.booleans()),
        "split_visits": draw(st.one_of(st.none(), st.integers(1, 50))),
        "alpha_visits": draw(st.one_of(st.none(), st.integers(1, 20))),
        "max_cells": n_x * n_d + draw(st.integers(0, 64)),  # the map's capacity: from the grid up
    }


FIELDS = ENV_FIELDS | AGENT_FIELDS


def names_a_field(error: Exception) -> bool:
    return any(name in str(error) for name in FIELDS)


def check_pipeline(env_kwargs: dict, agent_kwargs: dict, seed: int) -> None:
    """Refused before any training with a ValueError naming a field, or: trains, tests
    greedily, checkpoints and resumes, every value finite."""
    try:
        config, agent = StereoNavConfig(**env_kwargs), AgentConfig(**agent_kwargs)
        env = StereoNavEnv(config, batch_size=[2, 1], seed=[seed, seed + 1])
        trainer = OnlineTrainer(env, agent)  # absent or rare starts are refused by the env, naming fields
    except ValueError as error:
        assert names_a_field(error), error
        return
    records = trainer.run(episodes=2)
    assert sorted(zip(records["run"].tolist(), records["episode"].tolist())) == [(0, 1), (0, 2), (1, 1), (1, 2)]
    assert bool(records["return"].isfinite().all())
    assert bool(((1 <= records["steps"]) & (records["steps"] <= config.max_episode_steps)).all())
    starts = evaluation_starts(config, 2, seed)
    depth = min(config.max_episode_steps, 10)  # starts needing more report -1, and are counted
    oracle = plan(config, starts["start_pose"], starts["target_position"], max_steps=depth)
    for test in evaluate(config, trainer.quantizer, trainer.q, starts, oracle_steps=oracle.steps):
        assert 0.0 <= test["success_rate"] <= 1.0
        assert all(math.isfinite(v) for k, v in test.items() if isinstance(v, float)), test
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "run.pt"
        save_checkpoint(trainer, path)
        twin = trainer_from_checkpoint(path)
    assert torch.equal(twin.q.values, trainer.q.values) and twin.quantizer.num_cells == trainer.quantizer.num_cells
    assert same_records(trainer.run(episodes=1), twin.run(episodes=1))  # the resumed run goes on as the original
    assert torch.equal(twin.q.values, trainer.q.values) and bool(torch.isfinite(trainer.q.values).all())


# Two halves of the accepted-config examples, so that xdist's workers share them.
@BUDGET
@given(env_kwargs=env_fields(), agent_kwargs=agent_fields(), seed=st.integers(0, 2**32))
def test_drawn_configs_train_test_checkpoint_and_resume_or_are_refused_by_name(env_kwargs, agent_kwargs, seed):
    check_pipeline(env_kwargs, agent_kwargs, seed)


@BUDGET
@given(env_kwargs=env_fields(), agent_kwargs=agent_fields(), seed=st.integers(2**32 + 1, 2**40))
def test_more_drawn_configs_train_test_checkpoint_and_resume_or_are_refused_by_name(env_kwargs, agent_kwargs, seed):
    check_pipeline(env_kwargs, agent_kwargs, seed)


# Each field pushed past its validator's bound (or given a wrong type): refused, by name.
PAST = {
    "arena_size": [0.0, -1.0, math.inf, math.nan, "4"],
    "target_width": [0.0, -0.01, 0.08, 0.2, math.nan],
    "target_height": [0.0, -1.0],
    "baseline": [0.0, -0.08, math.inf],
    "image_width": [0, -1, 3.5, True],
    "image_height": [0, -240, 2.0],
    "hfov_deg": [0.0, 180.0, 200.0, math.nan],
    "camera_height": [-0.01, math.inf],
    "turn_deg": [0.0, 180.0, -3.0],
    "forward_inches": [(), (0.0,), (-6.0,), (math.inf,), "6"],
    "catch_min_distance": [-0.1, 0.3, 1.0],
    "catch_max_distance": [0.0, 0.05, -1.0],
    "catch_half_width": [0.0, -0.05],
    "catch_reward": [0.0, -1.0, 1e31],
    "lost_reward": [0.0, 1.0, -1e31, -math.inf],
    "max_episode_steps": [0, -5, 2.5, True],
    "target_position": [(-0.1, 2.0), (2.0, 4.1), (2.0,), (math.nan, 2.0)],
    "target_margin": [-0.1, 2.0, 5.0],
    "pixel_block": [(0, 4), (7, 4), (4,), (2.0, 4), "4"],
    "background": [-1, 256, 0.5],
    "foreground": [256, 200],
    "from_pixels": [1, "yes"],
    "float_observation": [0, None],
    "n_x": [0, -1, 2.5],
    "n_d": [0, True],
    "alpha": [0.0, -0.1, 1.5, math.nan],
    "gamma": [-0.1, 1.1],
    "lam": [-0.1, 1.5, math.inf],
    "greedy_prob": [-0.01, 1.01],
    "trace": ["dutch", None],
    "lost_credit": ["none"],
    "loop_window": [1, 0, 2.5],
    "split": [1, "no"],
    "split_visits": [0, -3],
    "alpha_visits": [0, 1.5],
    "max_cells": [69, 0],
}


@settings(BUDGET, max_examples=5 * EXAMPLES)
@given(field=st.sampled_from(sorted(PAST)), data=st.data())
def test_a_field_past_its_bound_is_refused_naming_it(field, data):
    value = data.draw(st.sampled_from(PAST[field]))
    target = StereoNavConfig if field in ENV_FIELDS else AgentConfig
    with pytest.raises(ValueError) as error:
        target(**{field: value})
    assert field in str(error.value), (field, value, str(error.value))


@BUDGET
@given(fraction=reals(0.01, 0.99), reference=reals(0.01, 0.079), seed=st.integers(0, 2**32))
def test_width_equivalence_on_any_width_the_task_takes_is_finite_and_counts_its_clipped_estimates(
    fraction, reference, seed
):
    from torchrl.envs import TransformedEnv

    from torchrl_stereonav.transforms import WidthEquivalence

    try:  # widths across (0, b): those the task refuses (d' under 1 px) are refused by name
        config = StereoNavConfig(target_width=0.08 * fraction)
    except ValueError as error:
        assert "target_width" in str(error)
        return
    for estimate in (WidthEquivalence(reference), WidthEquivalence(reference, width=config.target_width,
                                                                   shift_x_left=True)):  # fmt: skip
        env = TransformedEnv(StereoNavEnv(config, batch_size=[4], seed=seed, max_episode_steps=8), estimate)
        td = env.rollout(12, break_when_any_done=False)
        bound = env.observation_spec["pseudo_disparity"].space.high.max()
        assert bool((td["next", "pseudo_disparity"].abs() <= bound).all())
        if estimate.width is None:
            assert bool(torch.isfinite(td["next", "width_estimate"]).all())
            assert int(td["next", "width_clipped"].sum()) <= estimate.clipped_steps <= estimate.estimated_steps
            assert bool((td["next", "width_estimate"] < 0.08).all())
