"""docs/config.md says what the code does: every key, its default and what it may be (issue 27)."""
from __future__ import annotations

from pathlib import Path

from torchcrack.run import configdoc
from torchcrack.base import rules

DOC = Path(__file__).resolve().parent.parent / "docs" / "config.md"


def test_the_config_doc_agrees_with_the_code():
    assert configdoc.check(DOC.read_text()) == [], "rewrite it: python -m torchcrack.run.configdoc docs/config.md"


def test_a_doc_that_drifts_is_caught():
    text = DOC.read_text()
    assert any("[lattice] n: the doc's default `21`" in d
               for d in configdoc.check(text.replace("| `[lattice] n` | `20` |", "| `[lattice] n` | `21` |")))
    assert configdoc.check(text.replace(rules.N.describe(), "an integer >= 3")) == [
        "[lattice] n: the doc allows 'an integer >= 3', the code 'an integer in [3, 10000]'"]
    dropped = "\n".join(l for l in text.splitlines() if not l.startswith("| `[run] workers`"))
    assert configdoc.check(dropped) == ["[run] workers: missing from the doc"]
    assert configdoc.render(configdoc.meanings(text)) == text          # regenerating keeps the meanings
