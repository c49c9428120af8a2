"""The speed reference the compiled core must beat: the same task and learner in plain Python.

One seed after another on one core, Python floats, lists and dicts, no framework and
no arrays: the env's motion, projection and catch test (eqs. 2-8), random starts, the
static 10 x 7 map, the paper's action rule and Watkins Q(lambda) with the best_static
preset's settings (accumulating traces, ``lost_credit="pair"``, ``alpha_visits=10``),
400 episodes per seed. It is kept here, not in the package, because its only job is
to be timed beside :func:`torchrl_stereonav.core.loop.train_chunk` by
``benchmarks/learner.py`` (it uses Python's ``random``, so its runs are its own, not
the package's seeds).
"""

from __future__ import annotations

import math
import random

from torchrl_stereonav.envs import StereoNavConfig
from torchrl_stereonav.statemap import log_edges, uniform_edges


def train(seed: int, episodes: int = 400, config: StereoNavConfig | None = None) -> int:
    """Trains one seed; returns the learning steps taken."""
    cfg = config or StereoNavConfig()
    rig, rng = cfg.rig, random.Random(seed)
    focal, cx, width = rig.focal, rig.cx, rig.image_width
    half_b, half_w, arena = rig.baseline / 2, cfg.target_width / 2, cfg.arena_size
    turn = math.radians(cfg.turn_deg)
    moves = [(turn, 0.0), (-turn, 0.0)] + [(0.0, v * 0.0254) for v in cfg.forward_inches]
    tx, ty = cfg.target_position
    x_edges, d_edges = uniform_edges(width, 10), log_edges(7)
    segment = [max(i for i in range(10) if x_edges[i] <= x) for x in range(width)]
    alpha, gamma, lam, greedy_prob, k = 0.6, 0.9, 0.8, 0.8, 10

    def see(x, y, h):
        c, s = math.cos(h), math.sin(h)
        dx, dy = tx - x, ty - y
        lateral, forward = dx * s - dy * c, dx * c + dy * s
        if forward <= 0:
            return None, False
        scale = focal / forward
        lo_l = cx + (lateral + half_b - half_w) * scale
        hi_l = cx + (lateral + half_b + half_w) * scale
        lo_r = cx + (lateral - half_b - half_w) * scale
        hi_r = cx + (lateral - half_b + half_w) * scale
        caught = cfg.catch_min_distance <= forward <= cfg.catch_max_distance and abs(lateral) <= cfg.catch_half_width
        if lo_r < 0 or hi_l > width:
            return None, caught
        x_left = min(max(math.floor(lo_l), 0), width - 1)
        x_right = min(max(math.ceil(hi_r) - 1, 0), width - 1)
        d = x_left - x_right
        region = sum(1 for e in d_edges if d >= e)
        return segment[x_left] * 7 + region, caught

    q: dict[int, list[float]] = {}
    visits: dict[tuple[int, int], int] = {}
    steps = 0
    for _ in range(episodes):
        while True:
            x, y, h = rng.random() * arena, rng.random() * arena, rng.random() * 2 * math.pi - math.pi
            cell, caught = see(x, y, h)
            if cell is not None and not caught:
                break
        traces: dict[tuple[int, int], float] = {}

        def act(cell):
            values = q.setdefault(cell, [0.0] * 5)
            allowed = [a for a in range(5) if values[a] >= 0] or list(range(5))
            if len(allowed) == 5 and all(v < 0 for v in values):
                return rng.randrange(5)
            best = max(values[a] for a in allowed)
            greedy = rng.choice([a for a in allowed if values[a] == best])
            others = [a for a in allowed if a != greedy]
            return rng.choice(others) if others and rng.random() >= greedy_prob else greedy

        action = act(cell)
        for t in range(cfg.max_episode_steps):
            steps += 1
            turn_by, distance = moves[action]
            nh = (h + turn_by + math.pi) % (2 * math.pi) - math.pi
            c, s = math.cos(nh), math.sin(nh)
            reach = min((arena - x) / c if c > 0 else -x / c if c < 0 else math.inf,
                        (arena - y) / s if s > 0 else -y / s if s < 0 else math.inf)  # fmt: skip
            travel = min(distance, reach)
            nx, ny = min(max(x + travel * c, 0.0), arena), min(max(y + travel * s, 0.0), arena)
            next_cell, caught = see(nx, ny, nh)
            lost = next_cell is None and not caught
            reward = 1000.0 if caught else (-1000.0 if lost else 0.0)
            if lost:
                next_cell = cell
            else:
                x, y, h = nx, ny, nh
            done = caught or t == cfg.max_episode_steps - 1
            next_action = act(next_cell)
            values, next_values = q[cell], q.setdefault(next_cell, [0.0] * 5)
            best = max(next_values)
            delta = reward + (0.0 if caught else gamma * best) - values[action]
            pair = (cell, action)
            if lost:
                values[action] += alpha * k / (k + visits.get(pair, 0)) * delta
                visits[pair] = visits.get(pair, 0) + 1
            else:
                traces[pair] = traces.get(pair, 0.0) + 1.0
                for (c_, a_), e in traces.items():
                    q[c_][a_] += alpha * k / (k + visits.get((c_, a_), 0)) * delta * e
                visits[pair] = visits.get(pair, 0) + 1
                if next_values[next_action] == best and not done:
                    for key in traces:
                        traces[key] *= gamma * lam
                else:
                    traces.clear()
            if done:
                break
            cell, action = next_cell, next_action
    return steps
