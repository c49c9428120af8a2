"""Every Python snippet of the README and docs runs as written, without a warning."""

from __future__ import annotations

import re
import textwrap
import warnings
from pathlib import Path

import pytest
import torchrl.collectors  # noqa: F401  (TorchRL's own import-time deprecations, before any capture)

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# Budgets the tests shrink: (page, text in the snippet, what the test runs instead).
# Each text must be in its snippet, so a docs edit that drops it fails here.
SHORTER = {"torchrl.md": [("total_frames=4 * 7040", "total_frames=4 * 64")]}


def snippets() -> list[tuple[str, str]]:
    """``(name, code)`` of every ```python block, dedented, with the budgets shrunk."""
    out = []
    for page in PAGES:
        blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
        for i, block in enumerate(blocks):
            code = textwrap.dedent(block)
            for text, shorter in SHORTER.get(page.name, []):
                code = code.replace(text, shorter)
            out.append((f"{page.name}[{i}]", code))
    return out


SNIPPETS = snippets()


def test_every_shrunk_budget_is_in_its_page():
    for page, pairs in SHORTER.items():
        text = (ROOT / "docs" / page).read_text()
        assert all(old in text for old, _ in pairs), page


def test_the_pages_hold_the_snippets_users_copy():
    names = [name for name, _ in SNIPPETS]
    assert sum(name.startswith("README.md") for name in names) == 1
    codes = "\n".join(code for _, code in SNIPPETS)
    for needle in ("ClipPPOLoss", "DQNLoss", "DQNTrainer", "agent.loss()", "SerialEnv", "OnlineTrainer"):
        assert needle in codes, needle


@pytest.mark.parametrize("name,code", SNIPPETS, ids=[name for name, _ in SNIPPETS])
def test_the_snippet_runs_without_warnings(name, code):
    namespace: dict = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        exec(compile(code, name, "exec"), namespace)
    assert not caught, [f"{w.category.__name__}: {w.message}" for w in caught]
    if "losses" in namespace:  # a loss was computed, finite
        values = [v for k, v in namespace["losses"].items() if k.startswith("loss")]
        assert values and all(bool(v.isfinite().all()) for v in values)
    if "metrics" in namespace:  # QLambdaLoss ran and applied steps
        assert int(namespace["metrics"]["steps"]) > 0 and bool(namespace["metrics"]["td_error"].isfinite())
    if "tests" in namespace:
        assert namespace["tests"] and all(0.0 <= t["success_rate"] <= 1.0 for t in namespace["tests"])
    env = namespace.get("env")
    if env is not None and hasattr(env, "close") and not getattr(env, "is_closed", True):
        env.close()
