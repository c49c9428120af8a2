"""Watkins Q(lambda) by hand, convergence, the exploration rule, split triggers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_stereonav.core.tabular import clear_cells, inherit
from torchrl_stereonav.statemap import HybridStateMap, SplitTrigger
from torchrl_stereonav.tabular import PaperExploration, TabularQ, WatkinsQLambda


def transition(s, a, r, s2, a2, terminated=False, done=None) -> TensorDict:
    done = terminated if done is None else done
    b = len(s) if isinstance(s, list) else 1
    as_list = lambda v: v if isinstance(v, list) else [v] * b  # noqa: E731
    return TensorDict(
        {
            "state_index": torch.tensor(as_list(s)),
            "action": torch.tensor(as_list(a)),
            "next": {
                "state_index": torch.tensor(as_list(s2)),
                "action": torch.tensor(as_list(a2)),
                "reward": torch.tensor(as_list(r), dtype=torch.float32).reshape(b, 1),
                "terminated": torch.tensor(as_list(terminated)).reshape(b, 1),
                "done": torch.tensor(as_list(done)).reshape(b, 1),
            },
        },
        [b],
    )


def make(num_cells=3, trace="accumulating"):
    q = TabularQ(num_cells, 2)
    return q, WatkinsQLambda(q, alpha=0.5, gamma=0.9, lam=0.8, trace=trace)


# ----------------------------------------------------------------------------- by hand
def test_figure2_by_hand_greedy_path():
    q, learner = make()
    q.table[2, 0] = 10.0
    assert learner.update(transition(0, 0, 0.0, 1, 0)).tolist() == [0.0]
    # delta = 0 + 0.9 * 10 - 0 = 9; e(0,0) = 0.72, e(1,1) = 1
    assert learner.update(transition(1, 1, 0.0, 2, 0)).tolist() == pytest.approx([9.0])
    assert q.table[0, 0].item() == pytest.approx(0.5 * 9 * 0.72)
    assert q.table[1, 1].item() == pytest.approx(4.5)
    # Terminal step: delta = 1 - 10 = -9, no bootstrap; e(0,0) = 0.5184, e(1,1) = 0.72, e(2,0) = 1
    assert learner.update(transition(2, 0, 1.0, 0, 0, terminated=True)).tolist() == pytest.approx([-9.0])
    assert q.table[2, 0].item() == pytest.approx(5.5)
    assert q.table[1, 1].item() == pytest.approx(4.5 - 4.5 * 0.72)
    assert q.table[0, 0].item() == pytest.approx(3.24 - 4.5 * 0.5184)
    assert learner.live_traces == 0  # cleared at the episode's end


def test_exploratory_next_action_cuts_the_traces():
    q, learner = make()
    q.table[2, 0] = 10.0
    learner.update(transition(0, 0, 0.0, 1, 0))
    learner.update(transition(1, 1, 0.0, 2, 1))  # a' = 1 is not greedy at s'=2 (Q = [10, 0])
    assert learner.live_traces == 0
    before = q.table.clone()
    learner.update(transition(2, 1, 1.0, 0, 0, terminated=True))
    # Only Q(2, 1) moves: delta = 1 - 0, trace 1. (Peng's/naive Q(lambda) would move Q(0,0), Q(1,1).)
    changed = (q.table != before).nonzero().tolist()
    assert changed == [[2, 1]] and q.table[2, 1].item() == pytest.approx(0.5)


def test_a_tied_next_action_counts_as_greedy():
    q, learner = make()
    q.table[1] = torch.tensor([3.0, 3.0], dtype=torch.float64)
    learner.update(transition(0, 0, 0.0, 1, 1))
    assert learner.live_traces == 1


def test_accumulating_versus_replacing():
    for trace, expected in (("accumulating", 0.5 * 1.72), ("replacing", 0.5)):
        q, learner = make(1, trace)
        learner.update(transition(0, 0, 0.0, 0, 0))
        learner.update(transition(0, 0, 1.0, 0, 0))
        assert q.table[0, 0].item() == pytest.approx(expected), trace


def test_replacing_clear_drops_the_other_actions_of_the_cell():
    # The robot takes action 0 in cell 0, stays in cell 0 and takes action 1, then reaches
    # cell 1 with a reward of 10. Only replacing_clear forgets that action 0 was on the trace.
    for trace, expected in (("accumulating", 0.5 * 10 * 0.72), ("replacing", 0.5 * 10 * 0.72), ("replacing_clear", 0.0)):
        q, learner = make(2, trace)
        learner.update(transition(0, 0, 0.0, 0, 1))
        learner.update(transition(0, 1, 10.0, 1, 0))
        assert q.table[0, 0].item() == pytest.approx(expected), trace
        assert q.table[0, 1].item() == pytest.approx(5.0), trace
    # Other cells' traces stay (and other runs' are never touched: cells are run-offset).
    q, learner = make(3, "replacing_clear")
    learner.update(transition(2, 0, 0.0, 0, 0))
    learner.update(transition(0, 0, 0.0, 0, 1))
    learner.update(transition(0, 1, 10.0, 1, 0))
    assert q.table[2, 0].item() == pytest.approx(0.5 * 10 * 0.72**2) and q.table[0, 0].item() == 0.0


def lost_transition(s, a, r, s2, a2, lost, done=False) -> TensorDict:
    td = transition(s, a, r, s2, a2, done=done)
    td["next", "lost"] = torch.tensor([lost])
    return td


def test_lost_credit_pair_teaches_only_the_undone_pair():
    results = {}
    for credit in ("traces", "pair"):
        q = TabularQ(3, 2)
        learner = WatkinsQLambda(q, alpha=0.5, gamma=0.9, lam=0.8, lost_credit=credit)
        learner.update(lost_transition(0, 0, 0.0, 1, 1, False))  # e(0,0) = 0.72 after the step
        learner.update(lost_transition(1, 1, -1000.0, 1, 0, True))  # lost: undone, still in cell 1
        after_loss = q.table.clone()
        learner.update(lost_transition(1, 0, 10.0, 2, 0, False))
        results[credit] = (after_loss, q.table.clone(), learner.live_traces)
    loss, final, live = results["traces"]
    assert loss[0, 0].item() == pytest.approx(-360.0) and loss[1, 1].item() == pytest.approx(-500.0)
    assert final[1, 1].item() == pytest.approx(-500.0 + 0.5 * 10 * 0.72) and live == 3
    loss, final, live = results["pair"]
    assert loss[0, 0].item() == 0.0 and loss[1, 1].item() == pytest.approx(-500.0)
    # The traces are as if the lost step had not happened: e(0,0) = 0.72, not decayed again.
    assert final[0, 0].item() == pytest.approx(0.5 * 10 * 0.72) and final[1, 0].item() == pytest.approx(5.0)
    assert final[1, 1].item() == pytest.approx(-500.0) and live == 2
    # A lost step that ends the episode (the step cap) still clears the traces.
    q = TabularQ(3, 2)
    learner = WatkinsQLambda(q, alpha=0.5, gamma=0.9, lam=0.8, lost_credit="pair")
    learner.update(lost_transition(0, 0, 0.0, 1, 1, False))
    learner.update(lost_transition(1, 1, -1000.0, 1, 0, True, done=True))
    assert learner.live_traces == 0


def test_lost_credit_pair_needs_the_lost_entry():
    q = TabularQ(2, 2)
    with pytest.raises(KeyError, match="lost"):
        WatkinsQLambda(q, lost_credit="pair").update(transition(0, 0, 0.0, 1, 0))
    with pytest.raises(ValueError, match="lost_credit"):
        WatkinsQLambda(q, lost_credit="blame")
    with pytest.raises(TypeError, match="q_module must be a TabularQ.*neural.QLambdaTrainer"):
        WatkinsQLambda(nn.Linear(2, 2))


def test_termination_versus_truncation():
    q, learner = make()
    q.table[1] = torch.tensor([100.0, 100.0], dtype=torch.float64)
    assert learner.update(transition(0, 0, 5.0, 1, 0, terminated=True)).tolist() == [5.0]
    q.table[0, 0] = 0.0
    # Truncated (done, not terminated): bootstrap from s', then clear traces.
    assert learner.update(transition(0, 0, 5.0, 1, 0, done=True)).tolist() == pytest.approx([95.0])
    assert learner.live_traces == 0


def test_batched_robots_share_the_table_with_own_traces():
    q, learner = make()
    q.table[2, 0] = 10.0
    # Two robots: updates from the same pre-step table are summed.
    learner.update(transition([0, 1], [0, 0], [0.0, 0.0], [2, 2], [0, 1]))
    assert q.table[0, 0].item() == pytest.approx(4.5) and q.table[1, 0].item() == pytest.approx(4.5)
    assert learner.live_traces == 1  # robot 1 explored: its trace is cut, robot 0's kept


def test_bad_hyperparameters():
    q = TabularQ(2, 2)
    for kwargs, match in ((dict(alpha=0.0), "alpha"), (dict(gamma=1.5), "gamma"),
                          (dict(lam=-0.1), "lam"), (dict(trace="dutch"), "trace"),
                          (dict(alpha_visits=0), "alpha_visits"), (dict(alpha_visits=True), "alpha_visits")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            WatkinsQLambda(q, **kwargs)
    with pytest.raises(TypeError, match="q_module must be a TabularQ"):
        WatkinsQLambda(nn.Linear(2, 2), alpha_visits=5)


def test_visit_count_step_size_averages_the_targets():
    """alpha * k / (k + n) with alpha = k = 1 is 1 / (n + 1): Q becomes the running mean."""
    q = TabularQ(2, 2)
    learner = WatkinsQLambda(q, alpha=1.0, gamma=0.9, lam=0.0, alpha_visits=1)
    for reward, mean in ((10.0, 10.0), (0.0, 5.0), (6.0, 16.0 / 3)):
        learner.update(transition(0, 1, reward, 1, 0, terminated=True))
        assert q.table[0, 1].item() == pytest.approx(mean)
    assert learner.visit_counts().tolist() == [0.0, 3.0, 0.0, 0.0]
    # With k = 2 the third update steps by 1 * 2 / (2 + 2) = 0.5.
    q2 = TabularQ(2, 2)
    halves = WatkinsQLambda(q2, alpha=1.0, gamma=0.9, lam=0.0, alpha_visits=2)
    for reward in (10.0, 0.0):
        halves.update(transition(0, 1, reward, 1, 0, terminated=True))
    before = q2.table[0, 1].item()  # 10, then 10 + 2/3 * (0 - 10)
    assert before == pytest.approx(10.0 / 3)
    halves.update(transition(0, 1, 6.0, 1, 0, terminated=True))
    assert q2.table[0, 1].item() == pytest.approx(before + 0.5 * (6.0 - before))
    # Cells added by a split start uncounted (a split gives them rows never visited).
    q3 = TabularQ(3, 2)
    thirds = WatkinsQLambda(q3, alpha=1.0, gamma=0.9, lam=0.0, alpha_visits=2)
    thirds.update(transition(0, 0, 4.0, 1, 0, terminated=True))
    no = np.zeros((2, 2), dtype=np.bool_)
    inherit(q3.array(), 0, 0, np.array([0, 2]), 2, no, False, no, False)  # cell 0 split into 0 and 2
    assert q3.table[2].tolist() == q3.table[0].tolist() == [4.0, 0.0]
    thirds.update(transition(2, 0, 1.0, 1, 0, terminated=True))
    assert thirds.visit_counts().tolist() == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert q3.table[2, 0].item() == pytest.approx(1.0)  # alpha = 1 on a fresh pair


def test_a_split_forgives_clean_and_with_forgive_untried_untried_actions():
    # Parent row [-5, -3, 2, -1]: part 0 succeeded with action 0 (clean) and never tried 1;
    # part 1 failed action 3 and never tried 1. Only negative values are reset, to 0.
    clean = torch.tensor([[True, False, False, False], [False, False, False, False]])
    untried = torch.tensor([[False, True, False, False], [True, True, False, False]])
    rows = {}
    for forgive_clean, forgive_untried in ((False, False), (True, False), (False, True), (True, True)):
        q = TabularQ(3, 4, forgive_clean=forgive_clean, forgive_untried=forgive_untried)
        with torch.no_grad():
            q.table[1] = torch.tensor([-5.0, -3.0, 2.0, -1.0])
        table = q.follow_arrays()  # what SplitTrigger.split hands the split kernel
        inherit(table.values, 0, 1, np.array([1, 2]), 2, clean.numpy(), table.forgive_clean, untried.numpy(),
                table.forgive_untried)  # fmt: skip
        rows[forgive_clean, forgive_untried] = (q.table[1].tolist(), q.table[2].tolist())
        assert q.table[0].tolist() == [0.0] * 4  # other rows never change
    assert rows[False, False] == ([-5.0, -3.0, 2.0, -1.0], [-5.0, -3.0, 2.0, -1.0])
    assert rows[True, False] == ([0.0, -3.0, 2.0, -1.0], [-5.0, -3.0, 2.0, -1.0])
    assert rows[False, True] == ([-5.0, 0.0, 2.0, -1.0], [0.0, 0.0, 2.0, -1.0])
    assert rows[True, True] == ([0.0, 0.0, 2.0, -1.0], [0.0, 0.0, 2.0, -1.0])
    with pytest.raises(ValueError, match="forgive_untried must be a bool"):
        TabularQ(3, 4, forgive_untried=1)


# ----------------------------------------------------------------------------- convergence
def chain_q_star(n=4, gamma=0.9, reward=1.0) -> torch.Tensor:
    """Value iteration on a deterministic chain: action 1 moves right, 0 left; the right end pays."""
    q = torch.zeros(n, 2, dtype=torch.float64)
    for _ in range(500):
        v = q.amax(1)
        new = torch.zeros_like(q)
        for s in range(n):
            for a in (0, 1):
                s2 = max(s - 1, 0) if a == 0 else s + 1
                new[s, a] = reward if s2 == n else gamma * v[s2]
        q = new
    return q


def test_converges_to_q_star_on_a_deterministic_chain():
    n = 4
    q, learner = make(n)
    generator = torch.Generator().manual_seed(0)
    for _ in range(600):
        s = int(torch.randint(0, n, (), generator=generator))
        a = int(torch.randint(0, 2, (), generator=generator))
        for _ in range(50):
            s2 = max(s - 1, 0) if a == 0 else s + 1
            terminal = s2 == n
            a2 = int(torch.randint(0, 2, (), generator=generator))
            learner.update(transition(s, a, 1.0 if terminal else 0.0, min(s2, n - 1), a2, terminal))
            if terminal:
                break
            s, a = s2, a2
    torch.testing.assert_close(q.table, chain_q_star(n), atol=1e-6, rtol=0)


# ----------------------------------------------------------------------------- exploration
def draw(values, n=40_000, **kwargs):
    rule = PaperExploration(seed=1, **kwargs)
    td = TensorDict({"action_value": torch.tensor(values, dtype=torch.float64).expand(n, -1)}, [n])
    out = rule(td)
    return torch.bincount(out["action"], minlength=len(values)).double() / n, out["ambiguous"]


def test_exploration_probabilities():
    # Allowed: 0, 1, 3, 4 (2 is negative); best: 1 and 4 tied.
    freq, ambiguous = draw([1.0, 2.0, -1.0, 0.5, 2.0], greedy_prob=0.8)
    expected = [0.2 / 3, 0.5 * 0.8 + 0.5 * 0.2 / 3, 0.0, 0.2 / 3, 0.5 * 0.8 + 0.5 * 0.2 / 3]
    assert freq.tolist() == pytest.approx(expected, abs=0.01)
    assert not ambiguous.any()


def test_all_negative_is_ambiguous_and_random():
    freq, ambiguous = draw([-1.0, -2.0, -0.5, -3.0, -1.0], greedy_prob=0.8)
    assert freq.tolist() == pytest.approx([0.2] * 5, abs=0.01) and ambiguous.all()
    freq, ambiguous = draw([-1.0, -2.0, -0.5, -3.0, -1.0], greedy_prob=1.0, ambiguous="greedy")
    assert freq.tolist() == [0.0, 0.0, 1.0, 0.0, 0.0] and ambiguous.all()


def test_greedy_only_and_single_allowed_action():
    freq, _ = draw([0.0, 0.0, -1.0, -1.0, -1.0], greedy_prob=1.0)
    assert freq.tolist() == pytest.approx([0.5, 0.5, 0.0, 0.0, 0.0], abs=0.01)
    freq, _ = draw([-1.0, 3.0, -1.0, -1.0, -1.0], greedy_prob=0.8)
    assert freq.tolist() == [0.0, 1.0, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="greedy_prob"):
        PaperExploration(greedy_prob=1.2)


def test_the_deterministic_rule_is_the_first_best_allowed_action():
    """Under TorchRL's DETERMINISTIC type the action is the first best allowed value (the
    best value, as the best allowed one is it), the least bad one when none is allowed."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    generator = torch.Generator().manual_seed(0)
    values = torch.randint(-3, 3, (4000, 5), generator=generator).double()  # many ties
    allowed = values >= 0
    ambiguous = ~allowed.any(-1)
    allowed |= ambiguous.unsqueeze(-1)
    rule = PaperExploration(seed=0)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = rule(TensorDict({"action_value": values}, [4000]))
    assert torch.equal(out["action"], torch.where(allowed, values, -torch.inf).argmax(-1))
    assert torch.equal(out["ambiguous"], ambiguous) and bool(ambiguous.any())
    assert rule.counters.tolist() == [0]  # nothing drawn


def test_each_decision_takes_three_numbers_and_a_run_that_stands_still_none():
    rule = PaperExploration(seeds=[4, 5])
    values = torch.zeros(2, 3, 5, dtype=torch.float64)
    rule(TensorDict({"action_value": values}, [2, 3]))
    assert rule.counters.tolist() == [9, 9]
    rule(TensorDict({"action_value": values, "_step": torch.tensor([[True] * 3, [False] * 3])}, [2, 3]))
    assert rule.counters.tolist() == [18, 9]


# ----------------------------------------------------------------------------- triggers
def separable_cell(quantizer: HybridStateMap, cell: int) -> None:
    x0, x1, d0, d1 = quantizer.run_boxes()[cell].tolist()
    d = d0 + quantizer.d_low
    phys = torch.tensor([[x0, d], [x1 - 1, d]])
    quantizer.record(phys, torch.tensor([2, 2]), torch.tensor([True, False]))


def step_at(quantizer, cell, action, ambiguous=False, reward=0.0):
    x0, _, d0, _ = quantizer.run_boxes()[cell].tolist()
    return TensorDict(
        {
            "physical_state": torch.tensor([[x0, d0 + quantizer.d_low]]),
            "state_index": torch.tensor([cell]),
            "action": torch.tensor([action]),
            "ambiguous": torch.tensor([ambiguous]),
            "next": {"reward": torch.tensor([[reward]]), "done": torch.tensor([[False]])},
        },
        [1],
    )


def test_ambiguous_state_triggers_a_split_and_the_table_follows():
    quantizer = HybridStateMap()
    q = TabularQ(4096, 5)
    learner = WatkinsQLambda(q)
    trigger = SplitTrigger(quantizer, [q, learner])
    separable_cell(quantizer, 9)
    q.table[9] = -torch.arange(1.0, 6.0, dtype=torch.float64)  # all negative: ambiguous
    assert trigger.observe(step_at(quantizer, 12, 0)).tolist() == []
    cells = trigger.observe(step_at(quantizer, 9, 3, ambiguous=True, reward=-1000.0))
    assert cells.tolist() == [[0, 9]]  # (run, cell)
    results = trigger.split(cells)
    assert len(results) == 1 and quantizer.num_cells == 71
    # Children inherit the row; action 2 only succeeded in the new part: forgiven to 0 there.
    assert q.table[9].tolist() == [-1.0, -2.0, -3.0, -4.0, -5.0]
    assert q.table[70].tolist() == [-1.0, -2.0, 0.0, -4.0, -5.0]
    assert (q.table[71:] == 0).all()
    assert trigger.splits.tolist() == [1]


def test_the_table_follows_inside_the_split_kernel_and_other_followers_get_the_results():
    """SplitTrigger.split: the table's new rows are the parent's (through split_and_follow),
    a follow_split follower gets the same SplitResults, and anything else is refused."""
    quantizer = HybridStateMap()
    q = TabularQ(4096, 5)
    with torch.no_grad():
        q.table[20] = torch.tensor([1.0, -2.0, -3.0, 0.5, 4.0])

    class Recorder:
        def __init__(self):
            self.seen = []

        def follow_split(self, results):
            self.seen.append(results)

    recorder = Recorder()
    trigger = SplitTrigger(quantizer, [q, recorder], loop_window=4)
    separable_cell(quantizer, 20)
    results = trigger.split(torch.tensor([[0, 20]]))
    assert len(results) == 1 and recorder.seen == [results] and results[0].children[0] == 20
    children = list(results[0].children)
    assert len(children) == 2
    # Action 2 failed in one part and succeeded in the other: the clean part forgives its -3
    # (forgive_clean); the untried action 1 keeps its -2 (forgive_untried is off).
    assert sorted(q.table[children, 2].tolist()) == [-3.0, 0.0]
    assert q.table[children][:, [0, 1, 3, 4]].tolist() == [[1.0, -2.0, 0.5, 4.0]] * 2
    assert q.table[children[-1] + 1].tolist() == [0.0] * 5
    with pytest.raises(TypeError, match="followers must have follow_arrays"):
        SplitTrigger(quantizer, [object()])


def test_split_false_never_splits():
    quantizer = HybridStateMap()
    trigger = SplitTrigger(quantizer, loop_window=4, split=False)
    separable_cell(quantizer, 20)
    seen = [trigger.observe(step_at(quantizer, 20, a, ambiguous=True)).tolist() for a in (0, 1, 0, 1)]
    assert seen == [[], [], [], []] and quantizer.num_cells == 70
    assert trigger.loop_triggers.tolist() == [1] and trigger.ambiguous_triggers.tolist() == [4]


def test_split_clears_the_traces_of_the_split_cells_of_that_run_only():
    quantizer = HybridStateMap(runs=2)
    q = TabularQ(4096, 5, runs=2)
    learner = WatkinsQLambda(q, lam=1.0, gamma=1.0)
    trigger = SplitTrigger(quantizer, [q, learner])
    x0, x1, d0, _ = quantizer.run_boxes(1)[9].tolist()
    d = d0 + quantizer.d_low
    quantizer.record(torch.tensor([[[0, 0], [0, 0]], [[x0, d], [x1 - 1, d]]]), torch.full((2, 2), 2),
                     torch.tensor([[False, False], [True, False]]))  # fmt: skip
    step = TensorDict({"state_index": torch.tensor([[9], [9]]), "action": torch.tensor([[2], [2]]),
                       "next": {"state_index": torch.tensor([[9], [9]]), "action": torch.tensor([[2], [2]]),
                                "reward": torch.zeros(2, 1, 1), "terminated": torch.zeros(2, 1, 1, dtype=torch.bool),
                                "done": torch.zeros(2, 1, 1, dtype=torch.bool)}}, [2, 1])  # fmt: skip
    learner.update(step)
    assert learner.live_traces == 2
    results = trigger.split(torch.tensor([[1, 9]]))
    assert [r.run for r in results] == [1] and quantizer.num_cells == [70, 71]
    assert learner._value[0, 0].item() == 1.0 and learner._value[1, 0].item() == 0.0


@pytest.mark.parametrize("robots", [1, 64])
def test_follow_split_zeroes_exactly_the_traces_on_the_split_cells(robots):
    q = TabularQ(16, 5, runs=2)
    learner = WatkinsQLambda(q)
    generator = torch.Generator().manual_seed(0)
    learner.reserve(2 * robots, 8)
    table = 16 * 5  # entries of one run's table; run r's robots trace run r's entries
    index = torch.randint(0, table, (2 * robots, 8), generator=generator)
    index[robots:] += table
    index[:, :3] = torch.tensor([3 * 5 + 2, 15 * 5, 3 * 5 + 1])  # run 0's cells 3 and 15 stay
    index[robots:, :3] += table
    learner._index[:, :8] = index.numpy()
    learner._value[:, :8] = (torch.rand(2 * robots, 8, generator=generator, dtype=q.table.dtype) + 0.5).numpy()
    learner._length[:] = 8
    before = learner._value.copy()
    traces = learner.follow_arrays()  # what SplitTrigger.split hands the split kernel: run 1's cell 3 split into 3, 15
    assert traces.trace_length.shape == (2 * robots,)
    clear_cells(traces.trace_index, traces.trace_value, traces.trace_length, robots, 2 * robots, 5,
                np.array([16 + 3, 16 + 15]), 2)  # fmt: skip
    split = torch.isin(index // 5, torch.tensor([16 + 3, 16 + 15])).numpy()  # run 1's rows
    assert split.any() and (~split).any() and not split[:robots].any()
    assert (learner._value[:, :8] == np.where(split, 0.0, before[:, :8])).all()


def test_left_right_loop_triggers_a_split():
    quantizer = HybridStateMap()
    trigger = SplitTrigger(quantizer, loop_window=4)
    separable_cell(quantizer, 20)
    seen = [trigger.observe(step_at(quantizer, 20, a)).tolist() for a in (0, 1, 0, 1)]
    assert seen == [[], [], [], [[0, 20]]]
    # The history restarts after a trigger.
    assert trigger.observe(step_at(quantizer, 20, 0)).tolist() == []
    assert [trigger.observe(step_at(quantizer, 20, a)).tolist() for a in (2, 0, 1, 0)][-1] == []


def test_trigger_records_fail_and_succeed():
    quantizer = HybridStateMap()
    trigger = SplitTrigger(quantizer, loop_window=None)
    trigger.observe(step_at(quantizer, 5, 4, reward=-1000.0))
    trigger.observe(step_at(quantizer, 5, 3, reward=0.0))
    fail, succeed = quantizer.experience(5)
    assert fail.flatten(1).any(1).tolist() == [False, False, False, False, True]
    assert succeed.flatten(1).any(1).tolist() == [False, False, False, True, False]


# ----------------------------------------------------------------------------- runs
def test_runs_update_only_their_own_table_and_skip_rows_that_stand_still():
    q = TabularQ(3, 2, runs=2)
    learner = WatkinsQLambda(q, alpha=0.5, gamma=0.9, lam=0.8)
    q.table[:, 2, 0] = 10.0
    step = TensorDict({"state_index": torch.tensor([[1], [1]]), "action": torch.tensor([[1], [1]]),
                       "next": {"state_index": torch.tensor([[2], [2]]), "action": torch.tensor([[0], [0]]),
                                "reward": torch.zeros(2, 1, 1), "terminated": torch.zeros(2, 1, 1, dtype=torch.bool),
                                "done": torch.zeros(2, 1, 1, dtype=torch.bool)}}, [2, 1])  # fmt: skip
    assert learner.update(step).tolist() == pytest.approx([9.0, 9.0])
    assert q.table[:, 1, 1].tolist() == pytest.approx([4.5, 4.5])
    step.set("_step", torch.tensor([[True], [False]]))
    assert learner.update(step).tolist() == pytest.approx([9.0 - 4.5, 0.0])
    assert q.table[:, 1, 1].tolist() == pytest.approx([4.5 + 0.5 * 4.5 * 1.72, 4.5])
    assert learner._length.tolist() == [2, 1]  # the row that stood still kept its trace
    with pytest.raises(ValueError, match="runs"):
        learner.update(transition(0, 0, 0.0, 1, 0))


def test_a_run_of_an_exploration_batch_draws_what_it_draws_alone():
    values = torch.tensor([[0.0, 0.0, -1.0, 0.5, 0.5]], dtype=torch.float64).expand(3, 7, -1)
    batch = PaperExploration(seeds=[4, 5, 6])
    alone = PaperExploration(seeds=[5])
    for step in range(30):
        stepping = torch.tensor([True, step % 3 == 0, True]).view(3, 1).expand(3, 7)
        out = batch(TensorDict({"action_value": values.clone(), "_step": stepping}, [3, 7]))
        if step % 3 == 0:
            single = alone(TensorDict({"action_value": values[1:2].clone()}, [1, 7]))
            assert torch.equal(out["action"][1], single["action"][0])
