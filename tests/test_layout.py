"""The house drawing, held: the package's import graph has no circle, and no room imports one on a
floor above its own (docs/architecture.md); the old flat import paths still work, with a warning."""
import ast
import importlib
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "torchcrack"
# the floors, bottom up: a room may import its own floor's rooms and those below, never above
FLOORS = ["base", "model", "linalg", "loop", "oned", "data", "run", "paper", "bench"]


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = p.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the torchcrack modules it imports anywhere (also inside functions)."""
    graph = {}
    for name, path in mods.items():
        pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
        seen = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in mods]
                targets = subs if len(subs) == len(node.names) else subs + [base]
            else:
                continue
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name and t != "torchcrack":
                    seen.add(t)
        graph[name] = seen
    return graph


def _floor(name: str) -> int | None:
    parts = name.split(".")
    return FLOORS.index(parts[1]) if len(parts) > 2 and parts[1] in FLOORS else None


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state, stack = {}, []

    def visit(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state and (found := visit(w)):
                return found
        state[v] = 2
        stack.pop()
        return None
    for v in sorted(graph):
        if v not in state and (found := visit(v)):
            return found
    return None


def test_no_circle_and_no_arrow_back_up():
    mods = _modules()
    graph = _imports(mods)
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))
    up = [f"{a} -> {b}" for a, targets in graph.items() for b in targets
          if _floor(a) is not None and _floor(b) is not None and _floor(b) > _floor(a)]
    assert not up, up
    # every room is on a floor, but the package's public faces and its command line
    loose = {m for m in mods if _floor(m) is None and m.count(".") == 1} - {f"torchcrack.{f}" for f in FLOORS}
    assert loose == {"torchcrack.__main__", "torchcrack._moved", "torchcrack.cli", "torchcrack.statistics",
                     "torchcrack.warnings"}, loose


def test_the_drawing_catches_an_arrow_back_up_and_a_circle():
    mods = _modules()
    graph = _imports(mods)
    graph["torchcrack.model.lattice"] = graph["torchcrack.model.lattice"] | {"torchcrack.run.config"}
    assert _floor("torchcrack.run.config") > _floor("torchcrack.model.lattice")
    graph["torchcrack.run.config"] = graph["torchcrack.run.config"] | {"torchcrack.model.lattice"}
    assert _cycle(graph) is not None


def test_old_import_paths_warn_and_are_the_same_module():
    code = ("import warnings, sys\n"
            "warnings.simplefilter('error', DeprecationWarning)\n"
            "import torchcrack, torchcrack.loop.stepping as new, torchcrack.data.writer as writer\n"
            "try:\n    import torchcrack.stepping\nexcept DeprecationWarning as e:\n    print(e)\n"
            "warnings.simplefilter('ignore', DeprecationWarning)\n"
            "import torchcrack.stepping as old\nfrom torchcrack import dataset\n"
            "print(old is new, dataset is writer)\n"
            "import importlib; sys.modules.pop('torchcrack.rundir', None)\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    import torchcrack.rundir\n"
            "print([x.filename for x in w if issubclass(x.category, DeprecationWarning)])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=PKG.parent, check=True)
    assert out.stdout.splitlines() == [
        "torchcrack.stepping moved to torchcrack.loop.stepping (torchcrack 0.1.0); the old path goes in the next release",
        "True True", "['<string>']"]


def test_the_public_api_needs_no_old_path():
    """tc.simulate and friends, torchcrack.data and torchcrack.statistics import without a warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        import torchcrack as tc
        from torchcrack import data, statistics
        assert callable(tc.simulate) and callable(tc.make_lattice) and tc.Layers and tc.Settings
        assert callable(data.load) and data.CrackDataset and callable(statistics.snapshot)
        assert callable(statistics.from_image) and callable(statistics.junctions)
        with pytest.raises(ModuleNotFoundError):
            importlib.import_module("torchcrack.no_such_room")
