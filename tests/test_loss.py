"""QLambdaLoss: Watkins Q(lambda) and the split trigger on TorchRL collector batches."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
import torch
from torchrl.collectors import Collector

from helpers import run_recipe
from torchrl_stereonav import StereoNavEnv
from torchrl_stereonav.config import ExperimentConfig
from torchrl_stereonav.experiment import build_trainer
from torchrl_stereonav.statemap import SplitTrigger
from torchrl_stereonav.tabular import QLambdaLoss, WatkinsQLambda, collector_policy


def components(preset="paper", seeds=(0, 1), **agent):
    config = ExperimentConfig(preset=preset, seeds=seeds)
    if agent:
        config = ExperimentConfig(preset=preset, seeds=seeds, agent=config.agent.replace(**agent))
    return config, build_trainer(config)


def collect(config, holder, frames_per_robot, steps, **env):
    """Collector batches of ``holder``'s policy over the seeds of ``config`` (one robot each)."""
    runs = len(config.seeds)
    env = StereoNavEnv(config.env.replace(**env), batch_size=[runs, 1], seed=list(config.seeds))
    policy = collector_policy(env, holder.quantizer, holder.q, holder.exploration)
    return Collector(env, policy, frames_per_batch=runs * frames_per_robot, total_frames=runs * steps,
                     auto_register_policy_transforms=False)  # fmt: skip


def same_learning_state(a, b) -> None:
    assert torch.equal(a.q.table, b.q.table)
    assert torch.equal(a.quantizer.map.table, b.quantizer.map.table)
    assert torch.equal(a.quantizer.map.boxes, b.quantizer.map.boxes)
    assert torch.equal(a.trigger.counters, b.trigger.counters)
    la, lb = a.learner.state_dict(), b.learner.state_dict()
    assert la.keys() == lb.keys()
    for key in la:
        assert torch.equal(la[key], lb[key]) if isinstance(la[key], torch.Tensor) else la[key] == lb[key], key


@pytest.mark.parametrize("preset, agent", [("paper", {}), ("best", {}),
                                           ("paper", {"trace": "replacing_clear", "lost_credit": "pair"})])  # fmt: skip
def test_one_step_batches_give_exactly_the_own_loops_tables_maps_and_traces(preset, agent):
    """With one step per batch the collector's policy acts with the table the own loop acts
    with, so Collector + QLambdaLoss is OnlineTrainer, bit for bit (splits included)."""
    steps = 500
    config, own = components(preset, **agent)
    own.run(frames=steps)
    _, holder = components(preset, **agent)
    loss = QLambdaLoss(holder.learner, trigger=holder.trigger)
    applied = sum(int(loss(batch)["steps"]) for batch in collect(config, holder, 1, steps + 1))
    assert applied == 2 * steps  # the (steps + 1)-th step waits for its a'
    same_learning_state(own, holder)
    assert torch.equal(own.exploration.counters, holder.exploration.counters)
    if preset == "paper":
        assert int(own.trigger.splits.sum()) > 0  # the comparison covers splits


def test_a_prime_and_traces_carry_over_between_batches():
    """The same steps in one batch or cut into several give the same updates: the last
    step of a batch waits for its a' in the next one, and each robot's traces go on."""
    config, source = components("paper")
    batch = next(iter(collect(config, source, 24, 24, max_episode_steps=7)))  # episodes end inside it
    assert bool(batch["next", "done"].any())
    _, whole = components("paper")
    _, cut = components("paper")
    one, parts = QLambdaLoss(whole.learner, trigger=whole.trigger), QLambdaLoss(cut.learner, trigger=cut.trigger)
    one(batch)
    assert [int(parts(batch[..., a:b])["steps"]) for a, b in ((0, 5), (5, 6), (6, 24))] == [2 * 4, 2 * 1, 2 * 18]
    same_learning_state(whole, cut)
    assert cut.learner.live_traces > 0
    assert torch.equal(one.pending["action"], parts.pending["action"])
    assert int(parts.flush()["steps"]) == 2 and parts.pending is None and cut.learner.live_traces == 0


def test_the_loss_state_round_trips_through_torch_save_and_continues_exactly():
    config, source = components("paper")
    batches = list(collect(config, source, 20, 60))
    _, straight = components("paper")
    reference = QLambdaLoss(straight.learner, trigger=straight.trigger)
    for batch in batches:
        reference(batch)
    _, first = components("paper")
    loss = QLambdaLoss(first.learner, trigger=first.trigger)
    loss(batches[0])
    buffer = io.BytesIO()
    torch.save(loss.state_dict(), buffer)
    buffer.seek(0)
    _, resumed = components("paper")
    again = QLambdaLoss(resumed.learner, trigger=resumed.trigger)
    again.load_state_dict(torch.load(buffer, weights_only=True))
    for batch in batches[1:]:
        again(batch)
    same_learning_state(straight, resumed)
    assert torch.equal(reference.pending["physical_state"], again.pending["physical_state"])


def test_bad_batches_and_components_are_refused_with_what_is_wrong():
    config, holder = components("paper")
    batch = next(iter(collect(config, holder, 6, 6)))
    loss = QLambdaLoss(holder.learner, trigger=holder.trigger)
    with pytest.raises(KeyError, match=r"lacks \[\('next', 'reward'\), 'ambiguous'\]"):
        loss(batch.exclude(("next", "reward"), "ambiguous"))
    refused = r"a learner of 2 runs takes \[R=2, B, T\] batches \(or \[W, R, B, T\] of W stacked workers\), got \(2, 6\)"
    with pytest.raises(ValueError, match=refused):
        loss(batch[:, 0])
    broken = batch.clone()
    broken["collector", "traj_ids"][0, 0, 3:] += 7
    with pytest.raises(ValueError, match="goes on as trajectory .* without ending"):
        loss(broken)
    padded = batch.clone()
    padded.set(("collector", "mask"), torch.ones(batch.shape, dtype=torch.bool))
    with pytest.raises(ValueError, match="split_trajs=False"):
        loss(padded)
    loss(batch)
    with pytest.raises(ValueError, match=r"the batch has robots \(2, 2\), the previous one \(2, 1\)"):
        loss(torch.cat([batch, batch], 1))
    stray = WatkinsQLambda(holder.q)
    with pytest.raises(ValueError, match="followers must include the learner"):
        QLambdaLoss(stray, trigger=holder.trigger)
    with pytest.raises(ValueError, match="give trigger= or state_map="):
        QLambdaLoss(stray)
    with pytest.raises(TypeError, match="learner must be a WatkinsQLambda"):
        QLambdaLoss(holder.q, trigger=SplitTrigger(holder.quantizer))


def test_collector_qlambda_recipe_agrees_with_the_own_loop_over_eight_seeds(tmp_path: Path):
    """The issue's check at a small budget (1,504 steps, where the figures are not all at
    their ceiling): over 8 seeds, Collector + QLambdaLoss (8 steps per batch) and the own
    loop reach the same greedy-test figures: the 95% interval of each difference of means
    holds 0. The default budget's figures are in docs/torchrl.md. On best_static, the preset
    T = 8 was chosen on; at this budget the hybrid best's SPL difference does not hold 0
    (measured 2026-12-22; the default budget's comparison of best is in docs/torchrl.md)."""
    out = tmp_path / "collector"
    run_recipe("collector_qlambda.py", "--out", str(out), "--frames", "1504", "--preset", "best_static",
               "--no-progress")  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    assert results["agree"] == {"eval_success_rate": True, "steps_ratio_to_oracle": True, "spl": True}
    own, collected = results["own"]["runs"], results["collector"]["runs"]
    assert [r["seed"] for r in own] == [r["seed"] for r in collected] == list(range(8))
    assert own != collected  # four steps per batch: not the own loop's runs, the same figures
    assert (out / "comparison.png").stat().st_size > 0
    assert (out / "collector_qlambda").is_dir()  # the CSV logger's folder


def test_a_tabular_agent_wires_every_split_to_its_table_and_learner_and_checks_its_runs():
    from torchrl_stereonav.tabular import TabularAgent

    agent = TabularAgent(seeds=[3, 4], runs=2, image_width=160)
    assert agent.trigger.followers == [agent.q, agent.learner] and agent.trigger.map is agent.quantizer.map
    assert agent.quantizer.map.image_width == 160 and agent.exploration.keys.numel() == 2
    with pytest.raises(ValueError, match=r"one seed per run \(2\), got 1"):
        TabularAgent(seeds=[3], runs=2)
    with pytest.raises(ValueError, match="runs must be None or an int >= 1, got 0"):
        TabularAgent(seeds=[3], runs=0)
    with pytest.raises(TypeError, match="agent must be an AgentConfig"):
        TabularAgent({"alpha": 0.5})
