"""docs/config.md from the code: every config key with its default and what it may be.

The key list and the defaults come from the config's dataclasses (:mod:`torchcrack.run.config`),
the "allowed" column from the very rules that check the values (:mod:`torchcrack.base.rules`, the
registries' keys), so the doc cannot drift from the code: ``tests/test_configdoc.py`` fails
when they differ. The "meaning" column is prose kept in the doc itself and carried over by
:func:`render`.

    python -m torchcrack.run.configdoc docs/config.md      # rewrite the generated columns in place
"""
from __future__ import annotations

import dataclasses
import re
import sys
import typing
from pathlib import Path

from . import config
from ..data import writer as dataset
from ..model import lattice, state
from ..base import rules
from ..loop.stepping import SETTINGS_RULES

HEAD = ("# Config keys\n\nAll quantities in the scaled units of the paper (eq. `scaling`): lengths in "
        "sqrt(kappa/k2) H,\nshrinking rate in C_b, time in C_b / (dC/dt), so that C == t. The default and "
        "allowed columns\nare generated from the code (`python -m torchcrack.run.configdoc docs/config.md`; "
        "`tests/test_configdoc.py`\nchecks them); the meanings are written here.\n\n"
        "| key | default | allowed | meaning |\n|---|---|---|---|\n")
ROW = re.compile(r"^\| `\[(\w+)\] (\w+)` \| (.*?) \| (.*?) \| (.*) \|$")


def _rules() -> dict[str, list[rules.Rule]]:
    out: dict[str, list[rules.Rule]] = {}

    def add(table, rs):
        for r in rs:
            out.setdefault(f"{table}.{r.name}", []).append(r)
    add("lattice", lattice.RULES.values())
    add("model", state.RULES.values())
    add("run", SETTINGS_RULES + config.RUN_OUTPUT_RULES)
    add("dataset", dataset.RULES)
    add("sweep", (rules.SAMPLES, rules.ROOT_SEED))
    for key, r in state.RULES.items():                 # a swept list obeys its [model] rule per value
        out[f"sweep.{key}"] = [r]
    out["sweep.seed"] = [rules.SEED]
    return out


def _by_type(typ) -> str:
    if typ is bool:
        return "true or false"
    if typ is str:
        return "a string"
    if typ in (int, float):
        return "a number"
    return "see the meaning"


def rows() -> list[tuple[str, str, str]]:
    """(``[table] key``, default as TOML, what the value may be) for every config key, in table order."""
    cfg, found = config.Config(), _rules()
    out = []
    for table in config.TABLES:
        owner = getattr(cfg, table)
        hints = typing.get_type_hints(type(owner))
        for f in dataclasses.fields(owner):
            value = getattr(owner, f.name)
            if dataclasses.is_dataclass(value):
                value = dataclasses.asdict(value)
            elif isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
                value = [dataclasses.asdict(v) for v in value]
            default = config._toml_value(value) if value is not None else "(none)"
            rs = found.get(f"{table}.{f.name}")
            allowed = "; ".join(dict.fromkeys(r.describe(owner) for r in rs)) if rs else _by_type(hints[f.name])
            if table == "sweep" and f.name in state.RULES:
                allowed = f"a list, each value {allowed}; or a range {{min, max, log}} (with samples)"
            if table == "sweep" and f.name == "samples":
                allowed = f"0 (a cartesian design) or {allowed}"
            out.append((f"[{table}] {f.name}", default, allowed))
    return out


def meanings(text: str) -> dict[str, str]:
    """The meaning column of a config.md, by ``[table] key``."""
    return {f"[{m.group(1)}] {m.group(2)}": m.group(5) for line in text.splitlines() if (m := ROW.match(line))}


def render(meaning: dict[str, str]) -> str:
    """docs/config.md: the generated columns beside the meanings given (empty where none)."""
    body = "".join(f"| `{key}` | `{default}` | {_cell(allowed)} | {meaning.get(key, '')} |\n"
                   for key, default, allowed in rows())
    return HEAD + body


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def check(text: str) -> list[str]:
    """What a config.md says differently from the code: keys missing or extra, defaults and allowed
    values that differ, keys without a meaning; [] when it agrees."""
    doc = {f"[{m.group(1)}] {m.group(2)}": (m.group(3), m.group(4), m.group(5))
           for line in text.splitlines() if (m := ROW.match(line))}
    code = {key: (f"`{default}`", _cell(allowed)) for key, default, allowed in rows()}
    out = [f"{k}: missing from the doc" for k in code if k not in doc]
    out += [f"{k}: in the doc, not in the code" for k in doc if k not in code]
    for k in code.keys() & doc.keys():
        if doc[k][0] != code[k][0]:
            out.append(f"{k}: the doc's default {doc[k][0]}, the code's {code[k][0]}")
        if doc[k][1] != code[k][1]:
            out.append(f"{k}: the doc allows {doc[k][1]!r}, the code {code[k][1]!r}")
        if not doc[k][2].strip():
            out.append(f"{k}: no meaning in the doc")
    return sorted(out)


if __name__ == "__main__":
    path = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/config.md")
    old = meanings(path.read_text()) if path.exists() else {}
    path.write_text(render(old))
    print(f"{path}: {len(rows())} keys")
