"""The tiers of docs/testing.md as the Makefile runs them: `make test` runs every test not marked soak once.

Its first pytest run (pytest-xdist workers) leaves out the tests marked ``alone``; its second runs those,
collecting only the files the Makefile's grep for a ``@pytest.mark.alone`` decorator line names.  A test
marked another way (``pytest.param(..., marks=pytest.mark.alone)``, ``pytestmark``) would be in neither run.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_alone_mark_is_a_decorator_line_the_makefile_finds():
    uses = []
    for path in sorted(p for p in (ROOT / "test").glob("test_*.py") if p.name != Path(__file__).name):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if re.search(r"mark\.alone\b", line) and not line.lstrip().startswith(("#", '"', "'")):
                uses.append((path.name, number, line))
    assert uses, "no test is marked alone: docs/testing.md names them"
    odd = [u for u in uses if not u[2].startswith("@pytest.mark.alone")]
    assert not odd, f"marked alone but not by a '@pytest.mark.alone' line at the start of the line: {odd}"
    dry = subprocess.run(["make", "-n", "test"], cwd=ROOT, capture_output=True, text=True, timeout=60).stdout
    first = [line for line in dry.splitlines() if "-m pytest" in line and "not alone" in line]
    second = [line for line in dry.splitlines() if "-m pytest" in line and '"alone and not soak"' in line]
    assert len(first) == 1 and "-n " in first[0] and "not soak" in first[0], dry
    assert len(second) == 1, dry
    assert {name for name, _n, _l in uses} == {Path(word).name for word in second[0].split() if word.endswith(".py")}
