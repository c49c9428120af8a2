"""The suite's own bookkeeping: the slow marker names tests and modules that exist."""

from __future__ import annotations

import re
from pathlib import Path

import conftest

TESTS = Path(__file__).resolve().parent


def test_every_slow_name_is_a_test_of_the_suite():
    defined = {name for path in TESTS.glob("test_*.py")
               for name in re.findall(r"^def (test_\w+)", path.read_text(), flags=re.M)}  # fmt: skip
    assert conftest.SLOW_TESTS <= defined, sorted(conftest.SLOW_TESTS - defined)
    assert conftest.SLOW_MODULES <= {path.stem for path in TESTS.glob("test_*.py")}
