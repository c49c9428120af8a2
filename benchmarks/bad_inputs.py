"""Bad inputs, tried as a new user would: does each end in a clear error, or hang, or pass silently?

Every case calls the public API (env, configs, trainer, checkpoints, recipes) with
one bad input, under a time limit, and is classified:

- ``clear``: a ValueError / TypeError, a KeyError naming missing keys (TorchRL's way), or a
  recipe's exit with its message, that
  names what is wrong (the case's words are all in the message);
- ``late``: a clear error, but only after the recipe wrote to its output folder;
- ``obscure``: any other exception, or one whose message does not name the input;
- ``silent``: no error at all (the input was taken);
- ``hang``: still running at the time limit.

``idiom`` cases (6) are not bad inputs but TorchRL usage that must work (partial
resets, Ctrl-C and resume, failed and interrupted checkpoint writes): they are
``works`` when the result is right, else ``silent`` (a wrong result) or
``obscure`` (an exception). Writes the per-case outcomes and the counts as JSON.
It runs on any version of the package (``PYTHONPATH`` to another checkout measures
that one).

    python benchmarks/bad_inputs.py --out results/bad_inputs.json
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import pickle
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torchrl_stereonav  # noqa: E402
from torchrl.envs import StepCounter  # noqa: E402
from torchrl_stereonav import StereoNavConfig, StereoNavEnv  # noqa: E402
from torchrl_stereonav.cli import parse_config, write_json  # noqa: E402
from torchrl_stereonav.config import AgentConfig, EvalConfig, ExperimentConfig  # noqa: E402
from torchrl_stereonav.oracle import OraclePolicy, plan  # noqa: E402
from torchrl_stereonav.sweep import run_script  # noqa: E402
from torchrl_stereonav.tabular import WatkinsQLambda  # noqa: E402
from torchrl_stereonav.training import OnlineTrainer, concat_runs, load_checkpoint, save_checkpoint  # noqa: E402

RECIPES = Path(torchrl_stereonav.__file__).resolve().parents[1] / "recipes"
OUTCOMES = ("clear", "late", "obscure", "silent", "hang", "works")


@dataclass
class Config:
    """Bad-input probe settings (each field is a command-line option)."""

    out: Path = field(default=Path("results/bad_inputs.json"), metadata={"help": "JSON output"})
    timeout: int = field(default=20, metadata={"help": "seconds before a case counts as a hang"})


@dataclass
class Case:
    group: str
    name: str
    call: Callable[[Path], object]  # gets an empty folder; idioms return True when right
    words: tuple[str, ...] = ()  # a clear error names all of these
    idiom: bool = False


class _Hang(BaseException):
    pass


class RecipeRefused(Exception):
    """A recipe exited (a refused option or its own refusal) with this message."""

    def __init__(self, message: str, wrote: bool) -> None:
        super().__init__(message)
        self.wrote = wrote


def recipe(name: str, *args: str, out_name: str = "run", expect_exit: bool = True):
    """Runs ``recipes/name`` with ``--out FOLDER/out_name`` and ``args`` (as ``python recipes/name``)."""

    def call(folder: Path):
        out = folder / out_name
        before = sorted(p.name for p in out.iterdir()) if out.exists() else None
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                run_script(RECIPES / name, ["--out", str(out), *args])
        except SystemExit as error:
            text = f"{error.code if isinstance(error.code, str) else ''}\n{err.getvalue()}"
            # tyro's refusals are a box: its text without the frame, up to the pointer to --help.
            lines = [line.strip(" \u2502\u256d\u256e\u2570\u256f\u2500") for line in text.splitlines()]
            lines = [line for line in lines if line]
            cut = next((i for i, line in enumerate(lines) if line.startswith("For full helptext")), len(lines))
            message = " ".join(lines[:cut] or lines[-1:])
            after = sorted(p.name for p in out.iterdir()) if out.exists() else None
            raise RecipeRefused(message, wrote=after != before) from None
        return None

    return call


def tiny(*extra: str) -> tuple[str, ...]:
    return ("--seeds", "0", "--episodes", "2", "--eval.starts", "3", "--env.max_episode_steps", "30",
            "--no-progress", "--no-figures", *extra)  # fmt: skip


def dqn(*extra: str) -> tuple[str, ...]:
    return ("--seeds", "0", "--frames", "128", "--dqn.envs", "2", "--dqn.batch_size", "16", "--eval.starts", "2",
            "--no-progress", "--no-figures", *extra)  # fmt: skip


def env_reset(batch=(), **overrides):
    return lambda folder: StereoNavEnv(batch_size=batch, seed=0, **overrides).reset()


def given_start(pose, target=None):
    def call(folder):
        env = StereoNavEnv(batch_size=[1], seed=0)
        td = TensorDict({"start_pose": torch.tensor([pose], dtype=torch.float64)}, [1])
        if target is not None:
            td["target_position"] = torch.tensor([target], dtype=torch.float64)
        return env.reset(td, set_state=True)

    return call


def trained(folder: Path, **env) -> tuple[OnlineTrainer, Path]:
    trainer = OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[0, 1], **env))
    trainer.run(episodes=2)
    path = folder / "good.pt"
    save_checkpoint(trainer, path)
    return trainer, path


def tampered(change: Callable[[dict], None]):
    def call(folder):
        _, path = trained(folder)
        state = torch.load(path, weights_only=True)
        change(state)
        save_checkpoint(state, folder / "bad.pt")
        return load_checkpoint(OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[0, 1])), folder / "bad.pt")

    return call


def junk(data: bytes):
    def call(folder):
        (folder / "junk.pt").write_bytes(data)
        return load_checkpoint(OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[0, 1])), folder / "junk.pt")

    return call


def other_env(**env):
    def call(folder):
        _, path = trained(folder)
        return load_checkpoint(OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[0, 1], **env)), path)

    return call


def _evil(folder):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo code ran > " + str(folder / "ran.txt"),))

    (folder / "evil.pt").write_bytes(pickle.dumps({"format": Evil()}))
    try:
        load_checkpoint(OnlineTrainer(StereoNavEnv(seed=0)), folder / "evil.pt")
    finally:
        if (folder / "ran.txt").exists():
            raise AssertionError("loading the checkpoint executed code")


# ----------------------------------------------------------------------------- idioms
def _mask_reset(folder):
    env = StereoNavEnv(batch_size=[4], seed=0)
    before = env.reset()
    mask = torch.tensor([[True], [False], [True], [False]])
    after = env.reset(TensorDict({"_reset": mask}, [4]))
    return all(torch.equal(after[k][[1, 3]], before[k][[1, 3]]) for k in ("start_pose", "target_position", "x_left"))


def reset_after_catch(transformed: bool = False) -> bool:
    """The classic ``env.reset(env.step_mdp(td).set("_reset", done))`` after a catch draws a
    fresh, solvable start for the caught robot and leaves the other as it is."""
    from torchrl.envs import StepCounter, TransformedEnv

    base = StereoNavEnv(batch_size=[2], seed=0, privileged_observations=True)
    env = TransformedEnv(base, StepCounter()) if transformed else base
    # Row 0 is 1 m in front of the target: 24 + 6 inches catch it (see oracle.plan's example).
    pose = torch.tensor([[1.0, 2.0, 0.0], [3.0, 2.0, math.pi]], dtype=torch.float64)
    td = env.reset(TensorDict({"start_pose": pose}, [2]), set_state=True)
    for action in (4, 2):
        td["action"] = torch.tensor([action, 0])
        td = env.step(td)
        done = td["next", "done"]
        td = env.step_mdp(td)
    caught, kept = td["pose"][0].clone(), td["pose"][1].clone()
    out = env.reset(td.set("_reset", done))
    return (
        done.squeeze(-1).tolist() == [True, False]
        and not torch.equal(out["pose"][0], caught)
        and torch.equal(out["pose"][1], kept)
        and torch.equal(out["pose"], base.pose)
        and plan(base.config, out["pose"][:1], base.target_position[:1]).steps.item() > 0
    )


def _failed_load_changes_nothing(folder):
    trainer, path = trained(folder)
    state = torch.load(path, weights_only=True)
    state["episode"]["return"][0] = math.nan  # one of the last entries a load reads
    save_checkpoint(state, folder / "bad.pt")
    target = OnlineTrainer(StereoNavEnv(batch_size=[2, 1], seed=[0, 1]))
    target.run(episodes=1)
    before = target.q.table.clone(), target.quantizer.map.table.clone()
    try:
        load_checkpoint(target, folder / "bad.pt")
    except Exception:  # noqa: BLE001 - any refusal; what matters is the state after it
        pass
    return torch.equal(target.q.table, before[0]) and torch.equal(target.quantizer.map.table, before[1])


def _interrupted_save_keeps_the_old(folder):
    trainer, path = trained(folder)
    old = path.read_bytes()
    real = torch.save

    def broken(obj, file, *args, **kwargs):
        (file.write if hasattr(file, "write") else open(file, "wb").write)(b"half")
        raise KeyboardInterrupt

    torch.save = broken
    try:
        save_checkpoint(trainer, path)
    except KeyboardInterrupt:
        pass
    finally:
        torch.save = real
    return path.read_bytes() == old


def _ctrl_c_then_resume(folder):
    args = ("--seeds", "0-1", "--episodes", "8", "--eval.starts", "3", "--env.max_episode_steps", "40",
            "--no-progress", "--no-figures")  # fmt: skip
    with contextlib.suppress(RecipeRefused):
        recipe("state_map.py", *args, out_name="whole")(folder)
    original, count = OnlineTrainer._step, [0]

    def step(self, *a):
        count[0] += 1
        if count[0] == 60:
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, *a)

    OnlineTrainer._step = step
    try:
        recipe("state_map.py", *args, out_name="cut")(folder)
    except (KeyboardInterrupt, RecipeRefused):
        pass
    finally:
        OnlineTrainer._step = original
    with contextlib.suppress(RecipeRefused):
        recipe("state_map.py", *args, "--resume", out_name="cut")(folder)

    def read(name):
        path = folder / name / "results.json"
        data = json.loads(path.read_text()) if path.exists() else {}
        return {k: v for k, v in data.items() if k not in ("wall_seconds", "train_seconds")}

    return bool(read("whole")) and read("whole") == read("cut")


def _infinite_reward(folder):
    # A transition whose reward is infinite: the learner names the run, cell and update.
    from torchrl_stereonav.tabular import TabularQ, WatkinsQLambda

    step = TensorDict({"state_index": torch.tensor([1]), "action": torch.tensor([0]),
                       "next": {"state_index": torch.tensor([2]), "action": torch.tensor([0]),
                                "reward": torch.tensor([[math.inf]]), "terminated": torch.tensor([[False]]),
                                "done": torch.tensor([[False]])}}, [1])  # fmt: skip
    WatkinsQLambda(TabularQ(4, 2)).update(step)


def _collector_batch():
    """A ``[1, 6]`` batch (one robot, 6 steps) of a TorchRL Collector for a tabular agent's loss."""
    from torchrl.collectors import Collector

    from torchrl_stereonav.tabular import TabularAgent

    agent = TabularAgent()
    env = StereoNavEnv(batch_size=[1], seed=0)
    collector = Collector(env, agent.collector_policy(env), frames_per_batch=6, total_frames=6,
                          auto_register_policy_transforms=False)  # fmt: skip
    return agent, next(iter(collector))


def _loss_missing_keys(folder):
    # A batch without the reward and the exploration's flag: the loss names both.
    agent, batch = _collector_batch()
    agent.loss()(batch.exclude(("next", "reward"), "ambiguous"))


def _loss_broken_trajectory(folder):
    # A row whose trajectory id changes without a done: not one robot's steps.
    agent, batch = _collector_batch()
    batch["collector", "traj_ids"][0, 3:] += 5
    agent.loss()(batch)


def _serial_env(folder):
    from torchrl.envs import SerialEnv

    return OnlineTrainer(SerialEnv(2, lambda: StereoNavEnv(seed=0)))


def _existing_out(folder):
    recipe("state_map.py", *tiny(), out_name="run")(folder)
    (folder / "run" / "notes.txt").write_text("another run's file")
    try:
        recipe("state_map.py", *tiny(), out_name="run")(folder)
    except RecipeRefused as error:
        if not (folder / "run" / "notes.txt").exists():
            raise RecipeRefused(str(error), wrote=True) from None
        raise RecipeRefused(str(error), wrote=False) from None


def _resume_complete(folder):
    recipe("state_map.py", *tiny(), out_name="run")(folder)
    recipe("state_map.py", *tiny("--resume"), out_name="run")(folder)


def _resume_other_config(folder):
    (folder / "run").mkdir()
    (folder / "run" / "config.json").write_text(json.dumps({"seeds": [5]}))
    (folder / "run" / "status.json").write_text(json.dumps({"complete": False}))
    recipe("state_map.py", *tiny("--resume"), out_name="run")(folder)


def cases() -> list[Case]:
    inf, nan = math.inf, math.nan
    c = Case
    return [
        # --- env configs that leave no valid start (hangs before) or break the task
        c("env", "target_width=5, batch ()", env_reset((), target_width=5.0), ("target_width",)),
        c("env", "target_width=5, batch [8]", env_reset((8,), target_width=5.0), ("target_width",)),
        c("env", "hfov_deg=0.5, batch ()", env_reset((), hfov_deg=0.5), ("hfov_deg",)),
        c("env", "hfov_deg=0.5, batch [8]", env_reset((8,), hfov_deg=0.5), ("hfov_deg",)),
        c("env", "arena_size=inf", env_reset((), arena_size=inf), ("arena_size",)),
        c("env", "arena_size=nan", env_reset((), arena_size=nan), ("arena_size",)),
        c("env", "catch zone covering the arena, batch ()",
          env_reset((), catch_max_distance=5.0, catch_half_width=5.0), ("catch_max_distance",)),  # fmt: skip
        c("env", "catch zone covering the arena, batch [8]",
          env_reset((8,), catch_max_distance=5.0, catch_half_width=5.0), ("catch_max_distance",)),  # fmt: skip
        c("env", "catch_reward=inf", env_reset((4,), catch_reward=inf), ("catch_reward",)),
        c("env", "lost_reward=-inf", env_reset((4,), lost_reward=-inf), ("lost_reward",)),
        c("env", "catch_reward=1e308", env_reset((4,), catch_reward=1e308), ("catch_reward",)),
        c("env", "lost_reward=-1e308", env_reset((4,), lost_reward=-1e308), ("lost_reward",)),
        c("env", "target_width = baseline", env_reset((), target_width=0.08), ("target_width", "baseline")),
        c("env", "target_width > baseline", env_reset((), target_width=0.1), ("target_width", "baseline")),
        c("env", "hfov_deg=179.9", env_reset((), hfov_deg=179.9), ("hfov_deg",)),
        c("env", "image_width=1", env_reset((), image_width=1), ("image_width",)),
        c("env", "image_width=0", env_reset((), image_width=0), ("image_width",)),
        c("env", "forward_inches=(6, inf)", env_reset((), forward_inches=(6.0, inf)), ("forward_inches",)),
        c("env", "forward_inches='abc'", env_reset((), forward_inches="abc"), ("forward_inches",)),
        c("env", "max_episode_steps=0", env_reset((), max_episode_steps=0), ("max_episode_steps",)),
        c("env", "max_episode_steps=2.5", env_reset((), max_episode_steps=2.5), ("max_episode_steps",)),
        c("env", "target_position=(5, 5)", env_reset((), target_position=(5.0, 5.0)), ("target_position",)),
        c("env", "turn_deg=200", env_reset((), turn_deg=200.0), ("turn_deg",)),
        c("env", "background=300", env_reset((), background=300), ("background",)),
        c("env", "batch_size=[0]", env_reset((0,)), ("batch_size",)),
        c("env", "batch_size=[2, 2, 2]", env_reset((2, 2, 2)), ("batch_size",)),
        c("env", "unknown field", env_reset((), target_widht=0.05), ("target_widht",)),
        c("env", "device='cuda' without CUDA", lambda f: StereoNavEnv(device="cuda").reset(), ("device", "cuda")),
        c("env", "device='nonsense'", lambda f: StereoNavEnv(device="nonsense"), ("device",)),
        c("env", "env.to('meta')", lambda f: StereoNavEnv(seed=0).to("meta").reset(), ("meta",)),
        c("env", "seed=1.5", lambda f: StereoNavEnv(seed=1.5), ("seed",)),
        c("env", "seed=2**70", lambda f: StereoNavEnv(seed=2**70).reset(), ("seed",)),
        c("env", "seed=-1", lambda f: StereoNavEnv(batch_size=[1, 1], seed=[-1]).reset(), ("seed",)),
        c("env", "one seed for two runs", lambda f: StereoNavEnv(batch_size=[2, 1], seed=[0]), ("seed",)),
        c("env", "given target outside the arena", given_start([1.0, 2.0, 0.0], [4.5, 2.0]), ("target_position",)),
        c("env", "given NaN target", given_start([1.0, 2.0, 0.0], [nan, 2.0]), ("target_position",)),
        c("env", "given NaN pose", given_start([1.0, 2.0, nan]), ("pose",)),
        c("env", "given pose outside the arena", given_start([-1.0, 2.0, 0.0]), ("pose",)),
        c("env", "given pose facing away", given_start([1.0, 2.0, math.pi]), ("pose",)),
        c("env", "given pose of a wrong shape", lambda f: StereoNavEnv(seed=0).reset(
            TensorDict({"start_pose": torch.zeros(2, dtype=torch.float64)}, []), set_state=True), ("start_pose", "shape")),
        c("env", "given start under the current pose's key", lambda f: StereoNavEnv(seed=0).reset(
            TensorDict({"pose": torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64)}, []), set_state=True),
          ("start_pose",)),
        c("env", "set_state=True without a start", lambda f: StereoNavEnv(batch_size=[2], seed=0).reset(
            TensorDict({"target_position": torch.full((2, 2), 2.0, dtype=torch.float64)}, [2]), set_state=True),
          ("start_pose",)),
        c("oracle", "OraclePolicy on an env without the ground-truth pose", lambda f: StereoNavEnv(seed=0).rollout(
            3, OraclePolicy(StereoNavConfig())), ("privileged_observations",)),
        c("env", "given integer pose", lambda f: StereoNavEnv(seed=0).reset(
            TensorDict({"start_pose": torch.tensor([1, 2, 0])}, []), set_state=True), ("start_pose",)),
        c("oracle", "plan() to a target outside the arena", lambda f: plan(
            StereoNavConfig(), torch.tensor([1.0, 2.0, 0.0], dtype=torch.float64),
            torch.tensor([4.5, 2.0], dtype=torch.float64)), ("target_position",)),  # fmt: skip
        c("oracle", "plan() from a NaN pose", lambda f: plan(
            StereoNavConfig(), torch.tensor([math.nan, 2.0, 0.0], dtype=torch.float64)), ("pose",)),  # fmt: skip
        # --- agent, experiment and trainer arguments
        c("config", "AgentConfig(split='no')", lambda f: AgentConfig(split="no"), ("split",)),
        c("config", "AgentConfig(alpha=True)", lambda f: AgentConfig(alpha=True), ("alpha",)),
        c("config", "AgentConfig(gamma=True)", lambda f: AgentConfig(gamma=True), ("gamma",)),
        c("config", "AgentConfig(lam=nan)", lambda f: AgentConfig(lam=nan), ("lam",)),
        c("config", "AgentConfig(greedy_prob=-0.1)", lambda f: AgentConfig(greedy_prob=-0.1), ("greedy_prob",)),
        c("config", "AgentConfig(n_x=0)", lambda f: AgentConfig(n_x=0), ("n_x",)),
        c("config", "AgentConfig(trace='dutch')", lambda f: AgentConfig(trace="dutch"), ("trace",)),
        c("config", "AgentConfig(lost_credit='blame')", lambda f: AgentConfig(lost_credit="blame"), ("lost_credit",)),
        c("config", "ExperimentConfig(preset='fast')", lambda f: ExperimentConfig(preset="fast"), ("preset",)),
        c("config", "AgentConfig(loop_window=1)", lambda f: AgentConfig(loop_window=1), ("loop_window",)),
        c("config", "AgentConfig(max_cells=10)", lambda f: AgentConfig(max_cells=10), ("max_cells",)),
        c("config", "AgentConfig(alpha_visits=0)", lambda f: AgentConfig(alpha_visits=0), ("alpha_visits",)),
        c("config", "AgentConfig(split_visits=0)", lambda f: AgentConfig(split_visits=0), ("split_visits",)),
        c("config", "AgentConfig(boundary_visits=5)", lambda f: AgentConfig(boundary_visits=5), ("boundary_visits",)),
        c("config", "EvalConfig(starts=0)", lambda f: EvalConfig(starts=0), ("starts",)),
        c("config", "EvalConfig(seed=2**70)", lambda f: EvalConfig(seed=2**70), ("seed",)),
        c("config", "EvalConfig(ties='lowest')", lambda f: EvalConfig(ties="lowest"), ("ties",)),
        c("config", "ExperimentConfig(seeds=(1.5,))", lambda f: ExperimentConfig(seeds=(1.5,)), ("seeds",)),
        c("config", "ExperimentConfig(seeds=(2**70,))",
          lambda f: OnlineTrainer(StereoNavEnv(batch_size=[1, 1], seed=list(ExperimentConfig(seeds=(2**70,)).seeds))),
          ("seed",)),  # fmt: skip
        c("config", "ExperimentConfig(seeds=())", lambda f: ExperimentConfig(seeds=()), ("seeds",)),
        c("config", "ExperimentConfig(seeds=(0, 0))", lambda f: ExperimentConfig(seeds=(0, 0)), ("seeds",)),
        c("config", "ExperimentConfig n_x=400 on 320 px", lambda f: OnlineTrainer(
            StereoNavEnv(seed=0), ExperimentConfig(agent=AgentConfig(n_x=400)).agent), ("n_x",)),
        c("config", "ExperimentConfig n_d=40", lambda f: OnlineTrainer(
            StereoNavEnv(seed=0), ExperimentConfig(agent=AgentConfig(n_d=40)).agent), ("n_d",)),
        c("config", "ExperimentConfig(env=dict)", lambda f: ExperimentConfig(env={"n_x": 10}), ("env",)),
        c("trainer", "OnlineTrainer('env')", lambda f: OnlineTrainer("env"), ("env",)),
        c("trainer", "OnlineTrainer(env, dict)", lambda f: OnlineTrainer(StereoNavEnv(seed=0), {"n_x": 10}),
          ("agent",)),  # fmt: skip
        c("trainer", "OnlineTrainer(SerialEnv)", _serial_env, ("StereoNavEnv",)),
        c("trainer", "run(episodes=-1)", lambda f: OnlineTrainer(StereoNavEnv(seed=0)).run(episodes=-1),
          ("episodes",)),  # fmt: skip
        c("trainer", "run(episodes=1, frames=1)",
          lambda f: OnlineTrainer(StereoNavEnv(seed=0)).run(episodes=1, frames=1), ("episodes", "frames")),
        c("trainer", "run(episodes=1.5)", lambda f: OnlineTrainer(StereoNavEnv(seed=0)).run(episodes=1.5),
          ("episodes",)),  # fmt: skip
        c("trainer", "run(chunk=0)", lambda f: OnlineTrainer(StereoNavEnv(seed=0)).run(episodes=1, chunk=0),
          ("chunk",)),  # fmt: skip
        c("trainer", "run(fused=True) with an observation transform", lambda f: OnlineTrainer(
            StereoNavEnv(seed=0), observation_transform=StepCounter()).run(episodes=1, fused=True),
          ("fused", "observation transform")),  # fmt: skip
        c("trainer", "WatkinsQLambda on a network", lambda f: WatkinsQLambda(torch.nn.Linear(2, 5)),
          ("q_module", "TabularQ", "QLambdaTrainer")),  # fmt: skip
        c("trainer", "concat_runs of different B", lambda f: concat_runs([
            OnlineTrainer(StereoNavEnv(batch_size=[1, 1], seed=[0])).state_dict(),
            OnlineTrainer(StereoNavEnv(batch_size=[1, 2], seed=[1])).state_dict()]), ("B",)),  # fmt: skip
        c("learner", "an infinite reward", _infinite_reward, ("non-finite", "run", "cell")),
        c("learner", "QLambdaLoss on a batch without reward and ambiguous", _loss_missing_keys,
          ("'next', 'reward'", "ambiguous")),  # fmt: skip
        c("learner", "QLambdaLoss on a row that changes trajectory without a done", _loss_broken_trajectory,
          ("trajectory", "without ending")),  # fmt: skip
        # --- checkpoints
        c("checkpoint", "a text file", junk(b"epoch 3, loss 0.1\n" * 20), ("checkpoint",)),
        c("checkpoint", "an empty file", junk(b""), ("checkpoint",)),
        c("checkpoint", "random bytes", junk(bytes(range(256)) * 4), ("checkpoint",)),
        c("checkpoint", "a missing file", lambda f: load_checkpoint(OnlineTrainer(StereoNavEnv(seed=0)), f / "no.pt"),
          ("checkpoint",)),  # fmt: skip
        c("checkpoint", "code in the pickle", _evil, ("checkpoint",)),
        c("checkpoint", "another target_width", other_env(target_width=0.05), ("env_config",)),
        c("checkpoint", "another step cap", other_env(max_episode_steps=100), ("env_config",)),
        c("checkpoint", "another image width", other_env(image_width=160), ("env_config",)),
        c("checkpoint", "other observation keys", other_env(column_features=False), ("env_config",)),
        c("checkpoint", "float32 table", tampered(lambda s: s["q"].update(table=s["q"]["table"].float())),
          ("table",)),  # fmt: skip
        c("checkpoint", "NaN in the table",
          tampered(lambda s: s["q"]["table"].view(-1).__setitem__(0, nan)), ("table",)),  # fmt: skip
        c("checkpoint", "trace index out of range",
          tampered(lambda s: s["learner"]["index"].view(-1).__setitem__(0, 10**9)), ("index",)),  # fmt: skip
        c("checkpoint", "trace length out of range",
          tampered(lambda s: s["learner"]["length"].__setitem__(0, 10**6)), ("length",)),  # fmt: skip
        c("checkpoint", "NaN robot pose",
          tampered(lambda s: s["env"]["pose"].view(-1).__setitem__(2, nan)), ("pose",)),  # fmt: skip
        c("checkpoint", "robot outside the arena",
          tampered(lambda s: s["env"]["pose"].view(-1).__setitem__(0, 9.0)), ("pose",)),  # fmt: skip
        c("checkpoint", "negative counters",
          tampered(lambda s: s["counters"]["frames"].__setitem__(0, -5)), ("frames",)),  # fmt: skip
        c("checkpoint", "pending action out of range",
          tampered(lambda s: s["td"]["action"].view(-1).__setitem__(0, 9)), ("action",)),  # fmt: skip
        # --- recipes: every value checked before anything is written
        c("recipe", "state_map --agent.n_x 0", recipe("state_map.py", *tiny("--agent.n_x", "0")), ("n_x",)),
        c("recipe", "state_map --agent.n_x 400", recipe("state_map.py", *tiny("--agent.n_x", "400")), ("n_x",)),
        c("recipe", "state_map --agent.alpha 2", recipe("state_map.py", *tiny("--agent.alpha", "2")), ("alpha",)),
        c("recipe", "state_map --preset fast", recipe("state_map.py", *tiny("--preset", "fast")), ("preset",)),
        c("recipe", "evaluate --run of no finished run", recipe("evaluate.py", "--run", "runs/no_such_run",
                                                                 "--no-progress"), ("checkpoints",)),
        c("recipe", "evaluate --eval.starts 0", recipe("evaluate.py", "--eval.starts", "0", "--no-progress"), ("starts",)),
        c("recipe", "state_map --episodes -1", recipe("state_map.py", *tiny("--episodes", "-1")), ("episodes",)),
        c("recipe", "state_map --episodes 0", recipe("state_map.py", *tiny("--episodes", "0")), ("episodes",)),
        c("recipe", "state_map --eval.starts 0", recipe("state_map.py", *tiny("--eval.starts", "0")), ("starts",)),
        c("recipe", "state_map --seeds 1.5", recipe("state_map.py", *tiny("--seeds", "1.5")), ("1.5",)),
        c("recipe", "state_map --env.hfov_deg 179.9", recipe("state_map.py", *tiny("--env.hfov_deg", "179.9")),
          ("hfov_deg",)),  # fmt: skip
        c("recipe", "width_transfer --widths 0.09", recipe("width_transfer.py", *tiny("--widths", "0.09")),
          ("target_width",)),  # fmt: skip
        c("recipe", "initial_resolution --episodes 5 2",
          recipe("initial_resolution.py", "--seeds", "0", "--episodes", "5", "2", "--no-progress"), ("episodes",)),
        c("recipe", "initial_resolution --preset fast",
          recipe("initial_resolution.py", "--seeds", "0", "--preset", "fast", "--no-progress"), ("preset",)),
        c("recipe", "dqn_features --eval.starts 0", recipe("dqn_features.py", *dqn("--eval.starts", "0")),
          ("starts",)),  # fmt: skip
        c("recipe", "dqn_features --frames 0", recipe("dqn_features.py", *dqn("--frames", "0")), ("frames",)),
        c("recipe", "dqn_features --device cuda", recipe("dqn_features.py", *dqn("--device", "cuda")), ("device",)),
        c("recipe", "dqn_features --dqn.buffer_size 0", recipe("dqn_features.py", *dqn("--dqn.buffer_size", "0")),
          ("buffer_size",)),  # fmt: skip
        c("recipe", "collector_qlambda --frames 100 (not a multiple of 8 steps per batch)",
          recipe("collector_qlambda.py", "--seeds", "0", "--frames", "100", "--no-progress"), ("frames_per_robot",)),
        c("recipe", "collector_qlambda --frames-per-robot 0",
          recipe("collector_qlambda.py", "--seeds", "0", "--frames-per-robot", "0", "--no-progress"),
          ("frames_per_robot",)),  # fmt: skip
        c("recipe", "qlambda_network --qlambda.alpha 0",
          recipe("qlambda_network.py", "--seeds", "0", "--qlambda.alpha", "0", "--no-progress"), ("alpha",)),
        c("recipe", "qlambda_network --qlambda.optimizer rmsprop",
          recipe("qlambda_network.py", "--seeds", "0", "--qlambda.optimizer", "rmsprop", "--no-progress"),
          ("optimizer",)),  # fmt: skip
        c("recipe", "demo_rollout --starts 0", recipe("demo_rollout.py", "--starts", "0", "--no-progress"),
          ("starts",)),  # fmt: skip
        c("recipe", "--out holding another run", _existing_out, ("--overwrite",)),
        c("recipe", "--resume of a complete run", _resume_complete, ("complete",)),
        c("recipe", "--resume with another config", _resume_other_config, ("config",)),
        # --- idioms that must work
        c("idiom", "env.reset(TensorDict({'_reset': mask}))", _mask_reset, idiom=True),
        c("idiom", "env.reset(env.step_mdp(td).set('_reset', done)) after a catch",
          lambda f: reset_after_catch(), idiom=True),  # fmt: skip
        c("idiom", "the same through a TransformedEnv", lambda f: reset_after_catch(transformed=True), idiom=True),
        c("idiom", "a failed checkpoint load changes nothing", _failed_load_changes_nothing, idiom=True),
        c("idiom", "an interrupted save keeps the old checkpoint", _interrupted_save_keeps_the_old, idiom=True),
        c("idiom", "Ctrl-C, then --resume, equals an uninterrupted run", _ctrl_c_then_resume, idiom=True),
    ]


def classify(case: Case, timeout: int) -> tuple[str, str]:
    """``(outcome, message)`` of one case."""

    def alarm(signum, frame):
        raise _Hang

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(timeout)
    try:
        with tempfile.TemporaryDirectory() as folder:
            result = case.call(Path(folder))
    except _Hang:
        return "hang", f"still running after {timeout} s"
    except RecipeRefused as error:
        message = str(error)
        named = all(w.lower() in message.lower() for w in case.words)
        return ("late" if error.wrote else "clear") if named and not case.idiom else "obscure", message
    except (ValueError, TypeError, KeyError) as error:  # a KeyError naming the missing keys: TorchRL's convention
        message = f"{type(error).__name__}: {error.args[0] if isinstance(error, KeyError) and error.args else error}"
        named = all(w.lower() in message.lower() for w in case.words)
        return "clear" if named and not case.idiom else "obscure", message
    except BaseException as error:  # noqa: BLE001 - anything else is what this counts
        return "obscure", f"{type(error).__name__}: {error}"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    if case.idiom:
        return ("works", "") if result is True else ("silent", f"wrong result: {result!r}")
    return "silent", "accepted"


def main(argv: list[str] | None = None) -> dict:
    args = parse_config(Config, argv, description=__doc__.splitlines()[0])
    started = time.perf_counter()
    rows = []
    for case in cases():
        outcome, message = classify(case, args.timeout)
        rows.append({"group": case.group, "case": case.name, "outcome": outcome, "message": message[:300]})
        print(f"{outcome:8s} {case.group:10s} {case.name}: {' '.join(message.split())[:120]}", flush=True)
    bad = [r for r in rows if r["group"] != "idiom"]
    counts = {"bad_inputs": len(bad), **{o: sum(r["outcome"] == o for r in bad) for o in OUTCOMES[:-1]}}
    idioms = {o: sum(r["outcome"] == o for r in rows if r["group"] == "idiom") for o in ("works", "silent",
                                                                                         "obscure", "hang")}
    results = {
        "package": str(Path(torchrl_stereonav.__file__).resolve().parent),
        "counts": counts,
        "idioms": idioms,
        "cases": rows,
        "wall_seconds": time.perf_counter() - started,
    }
    write_json(args.out, results)
    print(f"bad inputs: {counts}; idioms: {idioms}")
    return results


if __name__ == "__main__":
    main()
