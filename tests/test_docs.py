"""The docs' code runs as written, without warnings."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"


def python_blocks(page: str, section: str) -> list[str]:
    """The ```python blocks of a docs page's ``## section`` (dedented)."""
    import textwrap

    text = (DOCS / page).read_text()
    body = text.split(f"\n## {section}\n", 1)[1].split("\n## ", 1)[0]
    return [textwrap.dedent(block) for block in re.findall(r"```python\n(.*?)```", body, flags=re.S)]


NETWORK_SNIPPETS = python_blocks("torchrl.md", "Networks")


def test_the_networks_section_has_its_three_compositions():
    assert len(NETWORK_SNIPPETS) == 3
    assert "ClipPPOLoss" in NETWORK_SNIPPETS[0] and "DQNLoss" in NETWORK_SNIPPETS[1]
    assert "DQNTrainer" in NETWORK_SNIPPETS[2]


@pytest.mark.parametrize("index", range(len(NETWORK_SNIPPETS)))
def test_the_network_compositions_run_without_warnings(index):
    namespace: dict = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        exec(compile(NETWORK_SNIPPETS[index], f"docs/torchrl.md#networks[{index}]", "exec"), namespace)
    own = [w for w in caught if not issubclass(w.category, DeprecationWarning)]
    assert not own, [str(w.message) for w in own]
    if "losses" in namespace:  # a loss was computed, finite
        values = [v for k, v in namespace["losses"].items() if k.startswith("loss")]
        assert values and all(bool(v.isfinite().all()) for v in values)
    if "tests" in namespace:
        assert len(namespace["tests"]) == 4 and all(0.0 <= t["success_rate"] <= 1.0 for t in namespace["tests"])
