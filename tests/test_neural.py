"""Networks as first-class learners: float observations, stacked seeds, the batched DQN."""

from __future__ import annotations

import copy
import io

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, InitTracker, TransformedEnv, check_env_specs

from torchrl_stereonav import StereoNavConfig, StereoNavEnv
from torchrl_stereonav.envs import scale_physical_state
from torchrl_stereonav.neural import DQNConfig, DQNTrainer, FloatObservation, PPOConfig, PPOTrainer, StackedDQN, StackedMLP
from torchrl_stereonav.neural.qlambda import QLambdaConfig, QLambdaTrainer
from torchrl_stereonav.neural.stacked import PADDED_OUTPUTS

SMALL = DQNConfig(frames=896, envs=4, frames_per_batch=8, updates_per_batch=1, batch_size=16, buffer_size=512,
                  hidden=(16, 16))  # fmt: skip
"""About 100 updates in well under a second: 112 batches of 2 steps, updates from the 4th."""


# ---------------------------------------------------------------------------- float observations


def test_float_observation_transform_scales_the_state_and_the_reward():
    env = TransformedEnv(StereoNavEnv(batch_size=[16], seed=3), Compose(InitTracker(), FloatObservation()))
    check_env_specs(env)
    td = env.rollout(40, break_when_any_done=False)
    for where in ((), ("next",)):
        physical = td[(*where, "physical_state")].double()
        observation = td[(*where, "observation")]
        assert observation.dtype == torch.float32
        assert torch.allclose(observation[..., 0].double(), physical[..., 0] / 319 * 2 - 1, atol=1e-6)
        assert torch.allclose(observation[..., 1].double(), physical[..., 1] / 32, atol=1e-6)
    # The reward is the env's over 1000: a catch +1, a lost step -1.
    raw = torch.where(td["next", "terminated"], 1000.0, torch.where(td["next", "lost"].unsqueeze(-1), -1000.0, 0.0))
    assert torch.equal(td["next", "reward"], raw * 1e-3)
    assert bool(td["next", "lost"].any()) and bool(td["next", "terminated"].any())


def test_the_env_option_writes_what_the_transform_writes():
    config = StereoNavConfig(float_observation=True)
    env = StereoNavEnv(config, batch_size=[2, 8], seed=[0, 1])
    check_env_specs(env)
    td = env.rollout(20, break_when_any_done=False)
    assert torch.equal(td["next", "observation"], scale_physical_state(td["next", "physical_state"], 320))
    spec = env.observation_spec["observation"]
    assert spec.dtype == torch.float32 and bool(spec.is_in(td["next", "observation"][:, :, 0]))
    assert torch.equal(spec.space.low[0, 0], torch.tensor([-1.0, -319 / 32]))


def test_float_observation_refuses_bad_scales():
    with pytest.raises(ValueError, match="reward_scale"):
        FloatObservation(reward_scale=0.0)
    with pytest.raises(ValueError, match="image_width"):
        FloatObservation(image_width=1)
    with pytest.raises(ValueError, match="float_observation"):
        StereoNavConfig(float_observation=1)


# ---------------------------------------------------------------------------- stacked networks


def test_a_seed_in_the_stack_is_the_seed_alone():
    stack = StackedMLP(2, 5, seeds=[4, 9, 11], hidden=(32, 32))
    alone = StackedMLP(2, 5, seeds=[9], hidden=(32, 32))
    for mine, its in zip(stack.parameters(), alone.parameters()):
        assert torch.equal(mine[1], its[0])  # the same initial weights, bit for bit
    x = torch.randn(3, 50, 2)
    assert torch.allclose(stack(x)[1], alone(x[1:2])[0], rtol=1e-6, atol=1e-6)


def test_the_stack_is_nn_linear_layers_and_the_dueling_head_by_hand():
    net = StackedMLP(2, 3, seeds=[0, 1], hidden=(4,), dueling=True)
    x = torch.randn(2, 6, 2)
    w0, w1 = net.weights
    b0, b1 = net.biases
    for s in range(2):
        h = torch.relu(x[s] @ w0[s] + b0[s])
        out = (h @ w1[s] + b1[s])[:, :4]  # V and three advantages; the rest is padding
        value, advantage = out[:, :1], out[:, 1:]
        assert torch.allclose(net(x)[s], value + advantage - advantage.mean(-1, keepdim=True), atol=1e-6)
    assert w1.shape[-1] == PADDED_OUTPUTS and not bool(w1[..., 4:].any())


def test_padding_columns_stay_zero_under_adam():
    net = StackedMLP(2, 5, seeds=[0, 1], hidden=(8,))
    optimizer = torch.optim.Adam(net.parameters(), lr=0.1, fused=True)
    for _ in range(5):
        optimizer.zero_grad()
        net(torch.randn(2, 10, 2)).square().sum().backward()
        optimizer.step()
    assert not bool(net.weights[-1][..., 5:].any()) and not bool(net.biases[-1][..., 5:].any())
    assert bool(net.weights[-1][..., :5].any())


def test_stacked_mlp_refuses_a_wrong_input():
    with pytest.raises(ValueError, match=r"\[2 seeds, \.\.\., 2\]"):
        StackedMLP(2, 5, seeds=[0, 1])(torch.zeros(3, 4, 2))


# ---------------------------------------------------------------------------- the DQN loss


def constant_q(config: DQNConfig, online: list[list[float]], target: list[list[float]]) -> StackedDQN:
    """A StackedDQN of 2 seeds whose networks output constant action values (last layer zero)."""
    learner = StackedDQN(StackedMLP(2, 3, seeds=[0, 1], hidden=(4,)), config)
    for net, values in ((learner.q, online), (learner.target, target)):
        with torch.no_grad():
            net.weights[-1].zero_()
            net.biases[-1].zero_()
            net.biases[-1][:, 0, :3] = torch.tensor(values)
    return learner


@pytest.mark.parametrize("double", [False, True])
def test_the_dqn_loss_by_hand(double):
    config = DQNConfig(hidden=(4,), gamma=0.9, double=double, loss="l2")
    learner = constant_q(config, online=[[1.0, 3.0, 2.0], [0.0, 0.0, 5.0]], target=[[4.0, 1.0, 2.0], [1.0, 2.0, 3.0]])
    batch = TensorDict({
        "observation": torch.zeros(2, 2, 2), "action": torch.tensor([[0, 1], [2, 2]]),
        "steps_to_next_obs": torch.tensor([[[1], [3]], [[1], [1]]]),
        "next": {"observation": torch.zeros(2, 2, 2), "reward": torch.tensor([[[1.0], [0.0]], [[-1.0], [0.0]]]),
                 "terminated": torch.tensor([[[True], [False]], [[False], [False]]])},
    }, [2, 2])  # fmt: skip
    # Seed 0: the next value is the target's max (4) or the target's value of the online argmax
    # (action 1: 1). Row 0 ends (y = 1); row 1 bootstraps over 3 steps: y = 0.9^3 * next.
    next0 = 1.0 if double else 4.0
    loss0 = ((1.0 - 1.0) ** 2 + (3.0 - 0.9**3 * next0) ** 2) / 2
    # Seed 1: online argmax is action 2, the target's max is action 2 too (3).
    loss1 = ((5.0 - (-1.0 + 0.9 * 3.0)) ** 2 + (5.0 - 0.9 * 3.0) ** 2) / 2
    assert torch.allclose(learner(batch), torch.tensor([loss0, loss1]), atol=1e-6)


def test_the_step_size_falls_linearly_to_the_last_batch():
    trainer = DQNTrainer(StereoNavConfig(), SMALL, seeds=[0])
    steps = []
    update = trainer.update
    trainer.update = lambda: (update(), steps.append(trainer.optimizer.param_groups[0]["lr"]))[0]
    trainer.run()
    batches = SMALL.frames // SMALL.frames_per_batch  # 112; updates from the 2nd batch (16 rows stored)
    assert steps[0] == pytest.approx(SMALL.lr * (1 - 1 / batches)) and steps[-1] == pytest.approx(SMALL.lr / batches)
    assert len(steps) == batches - 1 and all(a > b for a, b in zip(steps, steps[1:]))
    constant = DQNTrainer(StereoNavConfig(), SMALL.replace(anneal=False), seeds=[0])
    constant.run()
    assert constant.optimizer.param_groups[0]["lr"] == SMALL.lr


def test_soft_and_hard_target_updates():
    net = StackedMLP(2, 5, seeds=[0], hidden=(4,))
    soft = StackedDQN(net, DQNConfig(tau=0.25))
    hard = StackedDQN(copy.deepcopy(net), DQNConfig(target_update="hard", hard_period=3))
    for learner in (soft, hard):
        with torch.no_grad():
            for p in learner.q.parameters():
                p.add_(1.0)
    before = [p.clone() for p in soft.target.parameters()]
    soft.update_target(1)
    for old, new, online in zip(before, soft.target.parameters(), soft.q.parameters()):
        assert torch.allclose(new, old + 0.25 * (online - old))
    hard.update_target(2)
    assert not torch.equal(hard.target.weights[0], hard.q.weights[0])
    hard.update_target(3)
    assert all(torch.equal(t, q) for t, q in zip(hard.target.parameters(), hard.q.parameters()))


# ---------------------------------------------------------------------------- the batched trainer


def seed_rows(trainer: DQNTrainer, index: int) -> TensorDict:
    """Everything seed ``index`` of the trainer wrote to its replay, in order."""
    written = min(trainer._written, trainer.config.buffer_size)
    n = trainer.num_seeds
    return trainer.storage.get(torch.arange(written) * n + index)


def test_a_seed_in_a_batch_learns_what_it_learns_alone():
    # Every option that touches the arithmetic: 2-step returns, the dueling head, Huber, the
    # per-seed clip; the hard target runs in the resume test below.
    config = SMALL.replace(n_steps=2, dueling=True, double=True, loss="smooth_l1", max_grad_norm=1.0)
    batch = DQNTrainer(StereoNavConfig(), config, seeds=[3, 5, 8])
    alone = DQNTrainer(StereoNavConfig(), config, seeds=[5])
    together, single = batch.run(), alone.run()
    assert batch.updates == alone.updates >= 100
    # The same actions (and so the same transitions) at every step ...
    mine, its = seed_rows(batch, 1), seed_rows(alone, 0)
    assert torch.equal(mine["action"], its["action"])
    assert torch.equal(mine["next", "observation"], its["next", "observation"])
    # ... and every loss within 1e-5 relative, over every update.
    assert torch.allclose(together["loss"][:, 1], single["loss"][:, 0], rtol=1e-5, atol=1e-7, equal_nan=True)
    assert torch.equal(together["catches"][:, 1], single["catches"][:, 0])
    for p, q in zip(batch.learner.q.parameters(), alone.learner.q.parameters()):
        assert torch.allclose(p[1], q[0], rtol=1e-4, atol=1e-5)
    assert not torch.equal(seed_rows(batch, 0)["action"], seed_rows(batch, 1)["action"])  # other seeds, other runs


def whole_and_resumed(make, frames: int):
    """``(a trainer run through, one stopped after frames, saved, loaded into a fresh one and run on)``."""
    whole = make()
    whole.run()
    first = make()
    first.run(frames=frames)
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)
    buffer.seek(0)
    resumed = make()
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    resumed.run()
    return whole, resumed


def test_resume_mid_run_gives_the_uninterrupted_run():
    config = SMALL.replace(n_steps=3, target_update="hard", hard_period=7)
    whole, resumed = whole_and_resumed(lambda: DQNTrainer(StereoNavConfig(), config, seeds=[0, 1]), 400)
    for key in ("frames", "catches", "loss"):
        assert torch.equal(resumed.records[key], whole.records[key]) or torch.allclose(
            resumed.records[key].double(), whole.records[key].double(), equal_nan=True, rtol=0, atol=0)
    for p, q in zip(resumed.learner.q.parameters(), whole.learner.q.parameters()):
        assert torch.equal(p, q)
    assert torch.equal(seed_rows(resumed, 1)["action"], seed_rows(whole, 1)["action"])


def test_a_checkpoint_of_other_seeds_or_settings_is_refused():
    trainer = DQNTrainer(StereoNavConfig(), SMALL, seeds=[0, 1])
    trainer.run(frames=64)
    state = trainer.state_dict()
    with pytest.raises(ValueError, match="'seeds'"):
        DQNTrainer(StereoNavConfig(), SMALL, seeds=[0, 2]).load_state_dict(state)
    with pytest.raises(ValueError, match="'config'"):
        DQNTrainer(StereoNavConfig(), SMALL.replace(lr=0.5), seeds=[0, 1]).load_state_dict(state)
    state["counters"]["replay"] = torch.tensor([-1, 0])
    with pytest.raises(ValueError, match="counters.replay"):
        DQNTrainer(StereoNavConfig(), SMALL, seeds=[0, 1]).load_state_dict(state)


def test_bad_settings_and_devices_are_refused_with_their_names():
    with pytest.raises(ValueError, match="frames_per_batch must be a multiple of envs"):
        DQNConfig(envs=3, frames_per_batch=64)
    with pytest.raises(ValueError, match="target_update"):
        DQNConfig(target_update="polyak")
    with pytest.raises(ValueError, match="n_steps"):
        DQNConfig(n_steps=0)
    with pytest.raises(ValueError, match="buffer_size"):
        DQNConfig(buffer_size=10, batch_size=128)
    with pytest.raises(ValueError, match="device 'cuda:7' is not usable"):
        DQNTrainer(StereoNavConfig(), SMALL, seeds=[0], device="cuda:7")
    with pytest.raises(ValueError, match="seeds"):
        DQNTrainer(StereoNavConfig(), SMALL, seeds=[1, 1])


# ---------------------------------------------------------------------------- the batched PPO

SMALL_PPO = PPOConfig(frames=224, envs=4, frames_per_batch=16, epochs=4, minibatch_size=8, hidden=(16, 16))
"""112 updates (14 batches of 4 steps, 4 epochs of 2 minibatches) in under a second."""


def test_a_ppo_seed_in_a_batch_learns_what_it_learns_alone():
    config = SMALL_PPO
    batch = PPOTrainer(StereoNavConfig(), config, seeds=[2, 6, 9])
    alone = PPOTrainer(StereoNavConfig(), config, seeds=[6])
    actions = {id(batch): [], id(alone): []}
    for trainer in (batch, alone):
        act = trainer.act
        trainer.act = lambda td, t=trainer, act=act: (lambda out: (actions[id(t)].append(out["action"].clone()), out)[1])(act(td))
    together, single = batch.run(), alone.run()
    assert batch.updates == alone.updates >= 100
    assert all(torch.equal(a[1], b[0]) for a, b in zip(actions[id(batch)], actions[id(alone)]))
    assert torch.allclose(together["loss"][:, 1], single["loss"][:, 0], rtol=1e-5, atol=1e-6)
    for p, q in zip(batch.actor_net.parameters(), alone.actor_net.parameters()):
        assert torch.allclose(p[1], q[0], rtol=1e-4, atol=1e-5)


def test_ppo_actions_follow_the_policy():
    """The inverse-CDF draws sample the actor's categorical: with a fixed, known policy the
    action frequencies of 1,600 draws match its probabilities."""
    trainer = PPOTrainer(StereoNavConfig(), SMALL_PPO.replace(envs=400, frames_per_batch=800), seeds=[0, 1])
    with torch.no_grad():
        trainer.actor_net.weights[-1].zero_()
        trainer.actor_net.biases[-1].zero_()
        trainer.actor_net.biases[-1][:, 0, :5] = torch.log(torch.tensor([0.1, 0.2, 0.3, 0.15, 0.25]))
    td = trainer.env.reset()
    counts = torch.zeros(5)
    for _ in range(4):
        out = trainer.act(td)
        counts += torch.bincount(out["action"].reshape(-1), minlength=5)
        assert torch.allclose(out["action_log_prob"], torch.log(torch.tensor([0.1, 0.2, 0.3, 0.15, 0.25]))[out["action"]])
    assert torch.allclose(counts / counts.sum(), torch.tensor([0.1, 0.2, 0.3, 0.15, 0.25]), atol=0.02)


def test_ppo_resume_mid_run_gives_the_uninterrupted_run():
    whole, resumed = whole_and_resumed(lambda: PPOTrainer(StereoNavConfig(), SMALL_PPO, seeds=[0, 1]), 112)
    assert torch.equal(resumed.records["catches"], whole.records["catches"])
    assert torch.equal(resumed.records["loss"], whole.records["loss"])
    for p, q in zip(resumed.actor_net.parameters(), whole.actor_net.parameters()):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="'learner' is 'PPOTrainer'"):
        DQNTrainer(StereoNavConfig(), SMALL, seeds=[0, 1]).load_state_dict(whole.state_dict())


def test_ppo_settings_are_checked_by_name():
    with pytest.raises(ValueError, match="minibatch_size must divide"):
        PPOConfig(frames_per_batch=2048, minibatch_size=300)
    with pytest.raises(ValueError, match="clip_epsilon"):
        PPOConfig(clip_epsilon=0.0)
    with pytest.raises(TypeError, match="config must be a PPOConfig"):
        PPOTrainer(StereoNavConfig(), SMALL, seeds=[0])


def test_dqn_on_pixels_reads_the_column_profile():
    env = StereoNavConfig(pixel_block=(240, 4))
    trainer = DQNTrainer(env, SMALL.replace(frames=64, observation="pixels"), seeds=[0, 1])
    records = trainer.run()
    assert trainer.learner.q.mlp.weights[0].shape == (2, 2 * 80 + 2, 16)
    assert seed_rows(trainer, 0)["pixels"].shape[1:] == (2, 1, 80)
    assert bool(records["loss"][-1].isfinite().all()) and trainer.updates > 0
    with pytest.raises(ValueError, match="pixel_block"):
        DQNTrainer(StereoNavConfig(), SMALL.replace(observation="pixels"), seeds=[0])


# ---------------------------------------------------------------------------- the batched Q(lambda)

SMALL_QL = QLambdaConfig(frames=400, envs=4, hidden=(16, 16))
"""100 online updates (one per step of the 4 robots) in well under a second."""


def recorded_actions(trainer) -> list:
    """Makes ``trainer`` keep the actions of every step it takes; returns that list."""
    actions, act = [], trainer.act
    trainer.act = lambda td: (lambda out: (actions.append(out["action"].clone()), out)[1])(act(td))
    return actions


@pytest.mark.parametrize("dueling", [False, True])
def test_row_gradients_are_each_rows_own_autograd_gradient(dueling):
    net = StackedMLP(3, 4, seeds=[0, 1], hidden=(5, 6), dueling=dueling)
    x, action = torch.randn(2, 7, 3), torch.randint(0, 4, (2, 7))
    values, grads = net.row_gradients(x, action)
    assert torch.allclose(values, net(x))
    params = list(net.parameters())
    for n in range(2):
        for r in range(7):
            own = torch.autograd.grad(net(x)[n, r, action[n, r]], params)
            for grad, expected in zip(grads, own):
                assert torch.allclose(grad[n, r], expected[n], atol=1e-6)
                other = 1 - n
                assert torch.count_nonzero(expected[other]) == 0  # a row reaches its own seed alone


def test_one_qlambda_step_is_watkins_update_by_hand():
    """Plain steps (``optimizer="sgd"``), the paper's credit: theta += alpha mean_b(delta_b e_b),
    e_b = grad Q(s_b, a_b) at the first step, then decayed by gamma lambda where a' is greedy
    and the episode goes on, cut to zero elsewhere."""
    config = SMALL_QL.replace(optimizer="sgd", alpha=0.05, lost_credit="traces", envs=16)
    def make():  # every action allowed at first, so that the rule explores (values >= 0)
        trainer = QLambdaTrainer(StereoNavConfig(), config, seeds=[4])
        with torch.no_grad():
            trainer.mlp.biases[-1][..., :5] += 2.0
        return trainer

    trainer = make()
    before = [p.detach().clone() for p in trainer.mlp.parameters()]
    captured = {}
    learn = trainer.learn
    trainer.learn = lambda chunk: (captured.setdefault("chunk", chunk.clone()), learn(chunk))[1]
    trainer.run(frames=16)  # one step of the 16 robots
    step = captured["chunk"][..., 0]
    fresh = make()  # the same initial weights
    params = list(fresh.mlp.parameters())
    assert all(torch.equal(p, q) for p, q in zip(params, before))
    values = fresh.net(step["observation"])
    nxt = step["next"]
    target = nxt["reward"].squeeze(-1) + 0.9 * fresh.net(nxt["observation"]).amax(-1) * ~nxt["terminated"].squeeze(-1)
    delta = (target - values.gather(-1, step["action"].unsqueeze(-1)).squeeze(-1)).detach()
    expected = [p.detach().clone() for p in params]
    following = fresh.net(trainer._pending["observation"]).detach()
    a_next = trainer._next_action
    greedy = following.gather(-1, a_next.unsqueeze(-1)).squeeze(-1) == following.amax(-1)
    for b in range(16):
        grads = torch.autograd.grad(values[0, b, step["action"][0, b]], params, retain_graph=True)
        keep = bool(greedy[0, b]) and not bool(nxt["done"][0, b])
        for e, p_new, g, trace in zip(expected, trainer.mlp.parameters(), grads, trainer.traces):
            e.add_(g, alpha=0.05 * float(delta[0, b]) / 16)
            assert torch.allclose(trace[0, b], g[0] * (0.9 * 0.8 if keep else 0.0), atol=1e-6)
    for e, p_new in zip(expected, trainer.mlp.parameters()):
        assert torch.allclose(p_new, e, atol=1e-6)
    assert bool(greedy.any()) and not bool(greedy.all())  # both branches of the trace rule ran
    assert torch.allclose(trainer.records["loss"][0], delta.square().mean(-1), rtol=1e-5)


def test_a_lost_step_with_pair_credit_leaves_its_trace_alone():
    trainer = QLambdaTrainer(StereoNavConfig(), SMALL_QL.replace(envs=16), seeds=[0])
    seen = []  # (the step, every trace before its update)
    learn = trainer.learn
    trainer.learn = lambda chunk: (seen.append((chunk, [t.clone() for t in trainer.traces])), learn(chunk))[1]
    trainer.run(frames=16 * 40)
    lost_rows = 0
    for (chunk, before), (_, after) in zip(seen, seen[1:]):
        for b in chunk["next", "lost"][0, :, 0].nonzero().flatten().tolist():
            lost_rows += 1
            assert all(torch.equal(x[0, b], y[0, b]) for x, y in zip(before, after))
    assert lost_rows > 0


def test_a_qlambda_seed_in_a_batch_learns_what_it_learns_alone():
    batch = QLambdaTrainer(StereoNavConfig(), SMALL_QL, seeds=[2, 6, 9])
    alone = QLambdaTrainer(StereoNavConfig(), SMALL_QL, seeds=[6])
    actions = {id(batch): recorded_actions(batch), id(alone): recorded_actions(alone)}
    together, single = batch.run(), alone.run()
    assert batch.updates == alone.updates >= 100
    assert all(torch.equal(a[1], b[0]) for a, b in zip(actions[id(batch)], actions[id(alone)]))
    assert torch.allclose(together["loss"][:, 1], single["loss"][:, 0], rtol=1e-5, atol=1e-7)
    assert torch.equal(together["catches"][:, 1], single["catches"][:, 0]) and int(single["catches"].sum()) > 0
    for p, q in zip(batch.mlp.parameters(), alone.mlp.parameters()):
        assert torch.allclose(p[1], q[0], rtol=1e-4, atol=1e-5)
    assert not all(torch.equal(a[0], a[1]) for a in actions[id(batch)])  # other seeds, other runs


def test_qlambda_resume_mid_run_gives_the_uninterrupted_run():
    whole, resumed = whole_and_resumed(lambda: QLambdaTrainer(StereoNavConfig(), SMALL_QL, seeds=[0, 1]), 200)
    assert torch.equal(resumed.records["catches"], whole.records["catches"])
    assert torch.equal(resumed.records["loss"], whole.records["loss"])
    for p, q in zip(resumed.mlp.parameters(), whole.mlp.parameters()):
        assert torch.equal(p, q)
    for p, q in zip(resumed.traces, whole.traces):
        assert torch.equal(p, q)
    state = whole.state_dict()
    state["traces"][1] = state["traces"][1][:, :2]  # the traces of 2 robots where there are 4
    fresh = QLambdaTrainer(StereoNavConfig(), SMALL_QL, seeds=[0, 1])
    before = [p.clone() for p in fresh.mlp.parameters()]
    with pytest.raises(ValueError, match=r"traces\[1\]"):
        fresh.load_state_dict(state)
    assert all(torch.equal(p, q) for p, q in zip(before, fresh.mlp.parameters()))  # nothing changed


def test_qlambda_settings_and_pixels():
    with pytest.raises(ValueError, match="optimizer"):
        QLambdaConfig(optimizer="rmsprop")
    with pytest.raises(ValueError, match="lost_credit"):
        QLambdaConfig(lost_credit="none")
    with pytest.raises(ValueError, match="greedy_prob"):
        QLambdaConfig(greedy_prob=1.5)
    assert QLambdaConfig(envs=16).frames_per_batch == 16
    trainer = QLambdaTrainer(StereoNavConfig(pixel_block=(240, 4)), SMALL_QL.replace(frames=64, observation="pixels"),
                             seeds=[0, 1])  # fmt: skip
    records = trainer.run()
    assert trainer.mlp.weights[0].shape == (2, 2 * 80 + 2, 16) and trainer.traces[0].shape == (2, 4, 2 * 80 + 2, 16)
    assert bool(records["loss"].isfinite().all()) and trainer.updates == 16


# ---------------------------------------------------------------------------- prioritized replay


def test_prioritized_draws_follow_the_priorities_and_weigh_by_them():
    """Rows are drawn with probability p^alpha / sum p^alpha from each seed's own priorities,
    with weights (size P)^-beta over the largest; new rows get the largest priority (at least 1)."""
    config = SMALL.replace(prioritized=True, priority_alpha=1.0, priority_beta=0.5, batch_size=512, buffer_size=512)
    trainer = DQNTrainer(StereoNavConfig(), config, seeds=[0, 1])
    trainer.run(frames=16)  # 16 transitions a seed stored, no update yet
    assert trainer.updates == 0 and torch.equal(trainer.priorities[:, :16], torch.ones(2, 16))
    trainer.priorities[0, :16] = torch.tensor([1.0, 3.0] * 8)  # seed 0: odd slots 3 times as likely
    trainer.priorities[1, :16] = torch.tensor([4.0] + [0.0] * 15)  # seed 1: slot 0 only
    batch = trainer.sample()
    odd = (batch["slot"][0] % 2 == 1).double().mean()
    assert abs(float(odd) - 0.75) < 0.06 and bool((batch["slot"][1] == 0).all())
    expected = ((16 * torch.tensor([1.0, 3.0]) / 32) ** -0.5) / ((16 * 1.0 / 32) ** -0.5)
    assert torch.allclose(batch["priority_weight"][0], expected[batch["slot"][0] % 2].float())
    trainer.run(frames=32)  # the next rows enter at their seed's largest priority (no update yet)
    assert trainer.updates == 0 and torch.equal(trainer.priorities[:, 16:32], torch.tensor([[3.0], [4.0]]).expand(2, 16))


def test_a_prioritized_seed_in_a_batch_learns_what_it_learns_alone_and_resumes():
    config = SMALL.replace(prioritized=True)
    batch = DQNTrainer(StereoNavConfig(), config, seeds=[3, 5, 8])
    alone = DQNTrainer(StereoNavConfig(), config, seeds=[5])
    together, single = batch.run(), alone.run()
    assert batch.updates == alone.updates >= 100
    assert torch.equal(seed_rows(batch, 1)["action"], seed_rows(alone, 0)["action"])
    assert torch.allclose(together["loss"][:, 1], single["loss"][:, 0], rtol=1e-5, atol=1e-7, equal_nan=True)
    assert torch.allclose(batch.priorities[1], alone.priorities[0], rtol=1e-4, atol=1e-6)
    assert float(alone.priorities.max()) > 0 and not torch.equal(alone.priorities[0, :64], torch.ones(64))
    short = config.replace(frames=448)
    whole, resumed = whole_and_resumed(lambda: DQNTrainer(StereoNavConfig(), short, seeds=[0, 1]), 224)
    assert torch.equal(resumed.priorities, whole.priorities)
    assert torch.allclose(resumed.records["loss"], whole.records["loss"], rtol=0, atol=0, equal_nan=True)
    state = whole.state_dict()
    state["priorities"] = -state["priorities"]
    with pytest.raises(ValueError, match="priorities"):
        DQNTrainer(StereoNavConfig(), short, seeds=[0, 1]).load_state_dict(state)
