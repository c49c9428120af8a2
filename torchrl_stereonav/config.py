"""The learning agent's and the greedy tests' settings: one source of truth.

The paper's defaults are written here once. The env's settings are
:class:`~torchrl_stereonav.envs.StereoNavConfig`. Recipes compose the three
(``env``, ``agent``, ``eval``) and every field is a dotted command-line option
(``--agent.lam 0``, ``--env.max_episode_steps 100``; see :mod:`torchrl_stereonav.cli`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from torchrl_stereonav._checks import checked_device, is_seed
from torchrl_stereonav.envs.stereo_nav import StereoNavConfig

__all__ = ["BEST", "BEST_STATIC", "PAPER", "PRESETS", "AgentConfig", "EvalConfig", "ExperimentConfig", "check_choice", "check_device", "check_int", "check_real", "check_seed", "check_seeds"]

TRACES = ("accumulating", "replacing", "replacing_clear")
LOST_CREDITS = ("traces", "pair")
TIES = ("random", "first")


def check_int(name: str, value, low: int) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``value`` is an int ``>= low`` (bools are not)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")


def check_choice(name: str, value, choices: tuple) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def check_seed(name: str, value) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``value`` is a seed a ``torch.Generator`` takes."""
    # What a torch.Generator takes (and Generator.seed() draws): [0, 2**64 - 1].
    if not is_seed(value):
        raise ValueError(f"{name} must be an int in [0, 2**64 - 1], got {value!r}")


def check_seeds(name: str, value) -> tuple[int, ...]:
    """``value`` as a tuple of run seeds; ``ValueError`` naming ``name`` unless it is at least one
    seed a ``torch.Generator`` takes, none repeated (a repeated seed is the same run).

    Examples:
        >>> check_seeds("seeds", [3, 1])
        (3, 1)
        >>> check_seeds("seeds", (1, 1))
        Traceback (most recent call last):
        ...
        ValueError: seeds must not repeat (a repeated seed is the same run), got (1, 1)
    """
    try:
        seeds = tuple(value)
    except TypeError:
        seeds = ()
    if not seeds or not all(is_seed(s) for s in seeds):
        raise ValueError(f"{name} must be ints in [0, 2**64 - 1], at least one, got {value!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{name} must not repeat (a repeated seed is the same run), got {value!r}")
    return seeds


def check_device(name: str, value) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``value`` is a torch device usable here."""
    checked_device(value, name)


def check_real(name: str, value, low: float, high: float, *, open_low: bool = False) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``value`` is a finite number in the range."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (low < value if open_low else low <= value) and value <= high
    if not ok:
        raise ValueError(f"{name} must be a number in {'(' if open_low else '['}{low}, {high}], got {value!r}")


@dataclass(frozen=True)
class AgentConfig:
    """The learning agent. Defaults: the paper's Figure 6 run.

    Attributes:
        n_x: uniform ``x_left`` segments of the static map (paper: 10).
        n_d: logarithmic ``d'`` regions (paper: 7).
        alpha: Q(lambda) step size (paper: 0.6).
        gamma: discount (paper: 0.9).
        lam: trace decay lambda (paper: 0.8).
        greedy_prob: probability of the greedy action (the paper's epsilon, 0.8).
        trace: ``"accumulating"`` (paper), ``"replacing"`` or ``"replacing_clear"``
            (Singh and Sutton: replacing, and the other actions of the visited cell
            cleared); see :class:`~torchrl_stereonav.tabular.WatkinsQLambda`.
        lost_credit: ``"traces"`` (the paper's Figure 2: the TD error of a step that lost
            the target flows along every trace) or ``"pair"`` (it updates only the undone
            pair; see :class:`~torchrl_stereonav.tabular.WatkinsQLambda`).
        loop_window: alternating-turn length that triggers a split (None: never).
        split: split cells at all (False keeps the static map: no trigger splits).
        forgive_clean: reset inherited negative values of succeed-only actions after a split.
        forgive_untried: also reset an inherited negative value of an action a new part has
            neither failed nor succeeded (see :class:`~torchrl_stereonav.tabular.TabularQ`).
            The paper's rule avoids negative values while another action is >= 0, so a
            part that inherits its parent's failure of the forward steps never tries them
            again; with halving that leaves turn loops (docs/reproduction.md).
        max_cells: capacity of each run's map (splits past it are refused, learning goes on).
        split_visits: count-based adaptive splitting (AdaQL), not the paper: a cell is
            halved once its run has taken this many steps from it, instead of the paper's
            triggers (see :class:`~torchrl_stereonav.statemap.SplitTrigger`); None (the
            paper) keeps the paper's triggers.
        alpha_visits: not the paper: a step size decaying with the visits of each (cell,
            action) (see :class:`~torchrl_stereonav.tabular.WatkinsQLambda`); None keeps
            alpha constant.
    """

    n_x: int = 10
    n_d: int = 7
    alpha: float = 0.6
    gamma: float = 0.9
    lam: float = 0.8
    greedy_prob: float = 0.8
    trace: str = "accumulating"
    lost_credit: str = "traces"
    loop_window: int | None = 4
    split: bool = True
    forgive_clean: bool = True
    forgive_untried: bool = False
    max_cells: int = 4096
    split_visits: int | None = None
    alpha_visits: int | None = None

    def __post_init__(self) -> None:
        check_int("n_x", self.n_x, 1)
        check_int("n_d", self.n_d, 1)
        check_real("alpha", self.alpha, 0.0, 1.0, open_low=True)
        check_real("gamma", self.gamma, 0.0, 1.0)
        check_real("lam", self.lam, 0.0, 1.0)
        check_real("greedy_prob", self.greedy_prob, 0.0, 1.0)
        check_choice("trace", self.trace, TRACES)
        check_choice("lost_credit", self.lost_credit, LOST_CREDITS)
        if self.loop_window is not None:
            check_int("loop_window", self.loop_window, 2)
        for name in ("split", "forgive_clean", "forgive_untried"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        check_int("max_cells", self.max_cells, self.n_x * self.n_d)
        if self.alpha_visits is not None:
            check_int("alpha_visits", self.alpha_visits, 1)
        if self.split_visits is not None:
            check_int("split_visits", self.split_visits, 1)

    def replace(self, **changes) -> AgentConfig:
        """A copy with some fields changed; unknown names raise ``TypeError``."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class EvalConfig:
    """The greedy tests (the paper's epsilon = 1).

    Attributes:
        starts: test starts (paper: 100).
        seed: seed of the fixed, seeded start set (not a training seed).
        max_steps: step cap of a test (None: the env's ``max_episode_steps``).
        ties: how a test breaks ties for the best value. ``"random"`` (the default):
            uniformly, from a seeded stream. ``"first"``: the lowest action index,
            TorchRL's ``DETERMINISTIC`` exploration type, with no random number at all.
            The paper is silent on ties. They matter in cells a run has not learnt
            (every value 0): there ``"random"`` makes the test a random walk, and
            ``"first"`` always takes action 0 (docs/reproduction.md, "Ties in the
            greedy tests").
    """

    starts: int = 100
    seed: int = 2024
    max_steps: int | None = None
    ties: str = "random"

    def __post_init__(self) -> None:
        check_int("starts", self.starts, 1)
        check_seed("seed", self.seed)
        if self.max_steps is not None:
            check_int("max_steps", self.max_steps, 1)
        check_choice("ties", self.ties, TIES)


@dataclass
class ExperimentConfig:
    """What every learning recipe composes: seeds, then the env, agent and test settings.

    Recipes subclass it with their own fields (output folder, episodes, ...); every
    field is a command-line option, the nested ones dotted (``--agent.lam 0``).

    Attributes:
        seeds: the runs, trained together as one batch (``--seeds 0-31``).
        preset: the name of the :data:`PRESETS` entry that ``agent`` starts from
            (``--preset paper``; ``--agent.*`` options apply on top of it).
        env: the task (:class:`~torchrl_stereonav.envs.StereoNavConfig`).
        agent: the learner (:class:`AgentConfig`); None (the default) takes the preset's.
        eval: the greedy tests (:class:`EvalConfig`).
    """

    seeds: tuple[int, ...] = field(default=(0,), metadata={"help": "run seeds, e.g. 0-31 (one batch)"})
    preset: str = field(default="paper", metadata={"help": "agent settings to start from: paper, best or best_static"})
    env: StereoNavConfig = field(default_factory=StereoNavConfig)
    agent: AgentConfig = field(default=None)  # type: ignore[assignment]  # None: the preset's
    eval: EvalConfig = field(default_factory=EvalConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.preset, str) or self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {tuple(PRESETS)}, got {self.preset!r}")
        if self.agent is None:
            self.agent = PRESETS[self.preset]
        self.seeds = seeds = check_seeds("seeds", self.seeds)
        for name, kind in (("env", StereoNavConfig), ("agent", AgentConfig), ("eval", EvalConfig)):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f"{name} must be a {kind.__name__}, got {type(getattr(self, name)).__name__}")
        # The map's settings against the env's image (n_x segments of >= 1 px, n_d
        # distinct log edges), checked here so that a recipe refuses them before it
        # writes or runs anything.
        from torchrl_stereonav.statemap.map import D_RANGE, check_settings

        check_settings(self.agent.n_x, self.agent.n_d, runs=len(seeds), d_edges=None,
                       image_width=self.env.image_width, d_range=D_RANGE,
                       num_actions=self.env.num_actions, max_cells=self.agent.max_cells)  # fmt: skip
        after = getattr(super(), "__post_init__", None)  # a mixed-in config's checks (TrainOptions)
        if after is not None:
            after()


PAPER = AgentConfig()
"""The paper's settings (section 3, Figure 6)."""

BEST_STATIC = AgentConfig(lost_credit="pair", alpha_visits=10, loop_window=None)
"""The best configuration found on the paper's static 10 x 7 grid (docs/reproduction.md).

The paper's 10 x 7 map with ambiguous-state splits, its exploration rule and
Watkins Q(lambda) with alpha 0.6, gamma 0.9, lambda 0.8, with three changes:
a step that lost the target (and was undone) teaches only its own pair
(``lost_credit="pair"``), the step size decays with each pair's visits
(``alpha_visits=10``), and action loops no longer split cells
(``loop_window=None``). Chosen over 32 seeds on a validation start set (100
starts, seed 7; the tests use seed 2024), ranked by the share caught after 400
episodes, then steps over the oracle's; never on the test starts. With these
settings the 10 x 7 map never splits: it stays the static grid."""

BEST = BEST_STATIC.replace(n_d=6, split_visits=100, forgive_untried=True)
"""The best hybrid map found (docs/reproduction.md): :data:`BEST_STATIC`'s learner on the
paper's 10 x_left segments with 6 log d' regions (10 x 6 cells) whose cells split as learning goes.

Every cell is halved across its longer side (in pixels of x_left and of d') each time its
run has taken 100 steps from it (``split_visits=100``, count-based adaptive splitting), and a new
part forgets an inherited negative value of an action it has neither failed nor succeeded
(``forgive_untried=True``): without that, the paper's rule never tries again the forward steps
a coarse parent failed, and the parts loop on turns. Only the counts split: the paper's
triggers are still counted, and its exploration rule and Q(lambda) are unchanged.

Chosen on the validation starts (100 starts, seed 7), never on the test starts. First on seeds
0-31, from a 3 x 7 start halved every 50 visits: among the split rules tried, the one whose
caught share after 400 episodes is not below :data:`BEST_STATIC`'s by a significant margin
(99.5% against 99.7%) and whose steps over the oracle's are the lowest (1.40x against 1.62x). On
fresh training seeds that start fell behind (99.0% at 1.51x on seeds 32-127); with 6 d' regions
instead of 7 the same rule gave 99.6% at 1.30x there (3 x 6). Figure 7 (the test starts) then
pointed to the 10 x 6 start, which gave 99.9% at 1.21x (seeds 0-31) and 99.8% at 1.26x (seeds
32-127) on the validation starts. Last, its halving period: every 100 visits instead of 50 gave
99.9% at 1.18x, 100.0% at 1.17x and 99.9% at 1.19x on seeds 0-31, 32-127 and 128-223 (worst
seeds 99%, 99%, 97%) with about 35 new cells instead of 75, and the only period of 50-200 whose
worst seed stayed >= 97% on all three; a static 10 x 6 grid gives 1.27-1.32x there. Because a
test-start figure pointed to 10 x 6, its test-start figures are not a clean hold-out; a start
set used by nothing before (seed 4242, docs/reproduction.md) is."""

PRESETS: dict[str, AgentConfig] = {"paper": PAPER, "best": BEST, "best_static": BEST_STATIC}
"""Named agent settings: ``ExperimentConfig(preset=...)`` and the recipes' ``--preset``."""
