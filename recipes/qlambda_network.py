"""The paper's own loop with a network: Watkins Q(lambda) on an MLP over (x_left, d'), over seeds.

``OnlineTrainer(env, agent, q_module=...)``: the paper's exploration rule, the same
step-by-step TorchRL loop, and semi-gradient Watkins Q(lambda) with one trace per
parameter (:class:`~torchrl_stereonav.tabular.WatkinsQLambda` on a network) in place
of the table and its map. The network is an MLP 2-64-64-5 (tanh) on ``physical_state``
scaled to about [-1, 1]; the rewards are scaled by ``--reward-scale`` (TorchRL's
``RewardScaling``: +-1 instead of +-1000) so that a step of ``alpha * delta * e`` stays
small. Each of ``--seeds`` (8 by default; each seeds the env, the network's weights and
the exploration) learns ``--episodes`` episodes, then takes the same greedy tests as
the tabular recipes. Writes config.json, seeds/seed{s}.json (as each seed finishes;
``--resume`` trains only the unfinished seeds), results.json (``summary``: mean, 95%
interval and IQM over seeds), the TorchRL CSV logs and learning_curve.png to ``--out``.

The setting (``alpha`` 1e-3, ``lost_credit="pair"``, the reward scale) was chosen on
seed 0 and the validation starts (seed 7), never on the test starts: docs/reproduction.md.

    python recipes/qlambda_network.py --out runs/qlambda_network
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import torchrl_stereonav  # noqa: F401  (first: torch, tensordict and torchrl then import with the collector paused)

import matplotlib

matplotlib.use("Agg")

import torch  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.envs import RewardScaling  # noqa: E402

from torchrl_stereonav import StereoNavConfig, StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import RunOptions, config_to_dict, run_main, start_run  # noqa: E402
from torchrl_stereonav.config import BEST_STATIC, AgentConfig, EvalConfig, check_device, check_int, check_real, check_seeds  # noqa: E402
from torchrl_stereonav.dqn import StateFeatures, run_seeds, test_network  # noqa: E402
from torchrl_stereonav.stats import headline, summary_line  # noqa: E402
from torchrl_stereonav.training import OnlineTrainer  # noqa: E402

NETWORK = BEST_STATIC.replace(alpha=1e-3, alpha_visits=None)
"""The best_static preset's learner for a network (the settings its recorded results used;
``best``'s halving map is a table's): alpha 1e-3 (a table's 0.6 would be a huge gradient
step), no visit-count step size (it counts table entries); lambda 0.8, gamma 0.9, greedy 0.8
and ``lost_credit="pair"`` as the preset has them."""


@dataclass
class Config(RunOptions):
    """Q(lambda) with a network (each field is a command-line option; env/agent/eval ones dotted)."""

    out: Path = field(default=Path("runs/qlambda_network"), metadata={"help": "output directory"})
    seeds: tuple[int, ...] = field(default=tuple(range(8)), metadata={"help": "run seeds, e.g. 0-7 (one after another)"})
    episodes: int = field(default=400, metadata={"help": "learning episodes per seed (paper: 400)"})
    hidden: int = field(default=64, metadata={"help": "MLP width (two hidden tanh layers)"})
    reward_scale: float = field(default=1e-3, metadata={"help": "factor on the rewards the learner sees"})
    device: str = field(default="cpu", metadata={"help": "torch device of the env and the network"})
    env: StereoNavConfig = field(default_factory=lambda: StereoNavConfig(column_features=False))
    agent: AgentConfig = field(default_factory=lambda: NETWORK)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        self.seeds = check_seeds("seeds", self.seeds)
        check_int("episodes", self.episodes, 1)
        check_int("hidden", self.hidden, 1)
        check_real("reward_scale", self.reward_scale, 0.0, 1.0, open_low=True)
        check_device("device", self.device)
        if self.agent.alpha_visits is not None or self.agent.trace != "accumulating":
            raise ValueError("a network learner takes agent.alpha_visits None and agent.trace accumulating "
                             "(both are about table entries)")  # fmt: skip


def train_and_test(config: Config, seed: int) -> tuple[dict, list, float]:
    """One seed: ``config.episodes`` episodes of the paper's loop on the network, then the tests."""
    started = time.perf_counter()
    torch.manual_seed(seed)  # the network's initial weights
    env = StereoNavEnv(config.env, seed=seed, device=config.device)
    width, actions = env.config.image_width, env.config.num_actions
    net = nn.Sequential(StateFeatures(width), nn.Linear(2, config.hidden), nn.Tanh(), nn.Linear(config.hidden, config.hidden),
                        nn.Tanh(), nn.Linear(config.hidden, actions)).to(config.device)  # fmt: skip
    q = TensorDictModule(net, in_keys=["physical_state"], out_keys=["action_value"])
    trainer = OnlineTrainer(env, config.agent, q_module=q,
                            observation_transform=RewardScaling(loc=0.0, scale=config.reward_scale))  # fmt: skip
    records = trainer.run(episodes=config.episodes, progress=config.progress)
    train_seconds = time.perf_counter() - started
    result = test_network(env.config, q, config.eval)
    curve = list(zip(records["frame"].tolist(), records["caught"].double().tolist()))  # (frame, caught) per episode
    return result, curve, train_seconds


METHOD = "paper's loop, semi-gradient Watkins Q(lambda), MLP on (x_left, d')"


def main(argv: list[str] | None = None) -> dict:
    config, logger, run_dir = start_run(Config, argv, description=__doc__.splitlines()[0], exp_name="qlambda_network",
                                        keep_on_resume=True, replays_logs=False)  # fmt: skip
    print(f"config: {config_to_dict(config)}")
    results = run_seeds(config, run_dir, lambda seed: train_and_test(config, seed), method=METHOD,
                        title="Watkins Q(lambda) on an MLP (the paper's loop)", logger=logger)  # fmt: skip
    print(summary_line(headline(results["summary"], results["runs"]), seeds=len(results["runs"]),
                       seconds=results["wall_seconds"]))  # fmt: skip
    return results


if __name__ == "__main__":
    run_main(main)
