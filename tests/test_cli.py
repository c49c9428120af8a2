"""One command line across the recipes (tyro): the same option names everywhere, help text and
defaults for every option, suggestions on a typo, Hydra's spelling."""

from __future__ import annotations

import contextlib
import importlib
import io
import re
from pathlib import Path

import pytest

from torchrl_stereonav.cli import option_names, parse_config
from torchrl_stereonav.config import BEST, ExperimentConfig

RECIPES = sorted(p.stem for p in (Path(__file__).resolve().parent.parent / "recipes").glob("*.py")
                 if not p.name.startswith("_"))  # fmt: skip
WITH_AGENT = {"state_map", "initial_resolution", "width_transfer", "collector_qlambda"}
NETWORKS = {"dqn_features", "ppo", "qlambda_network"}  # where a device applies (the table is CPU code)
WITH_ENV = WITH_AGENT | NETWORKS | {"scene", "demo_rollout"}


def recipe(name: str):
    return importlib.import_module(f"recipes.{name}")


def help_entries(name: str, monkeypatch) -> dict[str, str]:
    """``{--flag: its help text and default}`` from the recipe's ``--help``."""
    monkeypatch.setenv("COLUMNS", "100")
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as stopped:
        recipe(name).main(["--help"])
    assert stopped.value.code == 0
    entries: dict[str, str] = {}
    current = None
    for line in (raw.strip().strip("\u2502").strip() for raw in out.getvalue().splitlines()):
        if line.startswith("--"):
            current = line.split()[0].rstrip(",")
            entries[current] = line[len(current):]
        elif not line or line[0] in "\u256d\u2570\u2500":
            current = None
        elif current is not None:
            entries[current] += " " + line
    return entries


def test_the_recipes_are_the_ones_this_file_knows():
    assert set(RECIPES) == WITH_ENV | {"sweep", "evaluate"}


@pytest.mark.parametrize("name", RECIPES)
def test_every_option_shows_help_text_and_a_default(name, monkeypatch):
    entries = help_entries(name, monkeypatch)
    names = option_names(recipe(name).Config)
    assert "logger" in names and "seeds" in names and "seed" not in names  # --seeds in every recipe
    assert ("device" in names) == (name in NETWORKS)
    budgets = {option for option in names if option in ("episodes", "frames") or option.endswith(".frames")}
    assert budgets <= {"episodes", "frames"}  # the budget's one name a unit
    assert ("preset" in names) == (name in WITH_AGENT) and ("env.max_episode_steps" in names) == (name in WITH_ENV)
    for option in names:
        flag = "--" + option.replace("_", "-")
        assert flag in entries, flag
        default = re.search(r"\(default: (.*?)\)", entries[flag])
        assert default is not None, (flag, entries[flag])
        text = entries[flag][: default.start()].strip()
        text = re.sub(r"^(, --\S+)?\s*(\{[^}]*\}\S*|\S*[A-Z]{3,}\S*)?", "", text).strip()  # the metavar
        assert len(text) > 3, (flag, entries[flag])


def test_a_misspelt_option_is_refused_with_the_nearest_ones(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit) as stopped:
        recipe("state_map").main(["--out", str(tmp_path / "run"), "--agent.lamda", "0"])
    assert stopped.value.code == 2
    err = capsys.readouterr().err
    assert "--agent.lamda" in err and "Perhaps you meant" in err and "--agent.lam FLOAT" in err
    assert not (tmp_path / "run").exists()


def test_hydra_spelling_flags_none_and_ranges(tmp_path):
    dashes = parse_config(ExperimentConfig, ["--preset", "best", "--agent.lam", "0", "--agent.loop-window", "None",
                                             "--agent.no-split", "--seeds", "0-2", "7"])  # fmt: skip
    hydra = parse_config(ExperimentConfig, ["preset=best", "agent.lam=0", "agent.loop_window=null",
                                            "--agent.no-split", "--seeds=0-2", "7"])  # fmt: skip
    assert dashes == hydra
    assert hydra.agent == BEST.replace(lam=0.0, loop_window=None, split=False) and hydra.seeds == (0, 1, 2, 7)
    # sweep's --common takes key=value values: only the config's own option names are rewritten
    (tmp_path / "v.json").write_text('{"paper": {}}')
    swept = parse_config(recipe("sweep").Config, ["--variants", str(tmp_path / "v.json"), "--common", "episodes=10",
                                                  "agent.lam=0"])  # fmt: skip
    assert swept.common == ("episodes=10", "agent.lam=0")


def test_the_network_recipes_take_the_shared_names(tmp_path):
    config = parse_config(recipe("dqn_features").Config, ["--seeds", "0-2", "--env.max_episode_steps", "50",
                                                          "--eval.starts", "7", "--dqn.lr", "0.01"])  # fmt: skip
    assert config.seeds == (0, 1, 2) and config.env.max_episode_steps == 50 and config.eval.starts == 7
    assert config.dqn.lr == 0.01 and parse_config(recipe("dqn_features").Config, []).seeds == tuple(range(8))
    qlambda = parse_config(recipe("qlambda_network").Config, ["--seeds", "4-5", "--frames", "640", "--qlambda.lam", "0.5"])
    assert qlambda.seeds == (4, 5) and (qlambda.qlambda.frames, qlambda.qlambda.lam) == (640, 0.5)


def test_library_modules_import_nothing_from_the_cli():
    import ast

    package = Path(__file__).resolve().parent.parent / "torchrl_stereonav"
    importers = []
    for path in package.rglob("*.py"):
        if path.name == "cli.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else \
                [a.name for a in node.names] if isinstance(node, ast.Import) else []  # fmt: skip
            if any(n == "torchrl_stereonav.cli" or n.endswith(".cli") for n in names):
                importers.append(path.relative_to(package).as_posix())
    assert importers == []
