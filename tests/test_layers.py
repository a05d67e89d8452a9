"""The dependency rule (DESIGN.md): library ``nsomo_cosim`` <- plants ``plants`` <- experiments ``analysis``.

The three folders install under one import name: ``plants/`` as ``nsomo_cosim.plants``, ``analysis/`` as
``nsomo_cosim.analysis`` (and the C sources ``fmus/`` as ``nsomo_cosim.fmus``). No module imports a higher
layer, no module imports a folder by its bare top-level name (installed, that name does not exist), and no
module names another layer's module in a string (an ``importlib.import_module`` target, a ``"module:attr"``
plugin spec, a config value). ``nsomo_cosim.fmus`` is the C-source resource package, found only through
``nsomo_cosim.resources``.
"""

import ast
import collections
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: folder in the tree -> installed package name
INSTALLED = {"nsomo_cosim": "nsomo_cosim", "plants": "nsomo_cosim.plants", "analysis": "nsomo_cosim.analysis"}
RANK = {"nsomo_cosim": 0, "nsomo_cosim.plants": 1, "nsomo_cosim.analysis": 2}
BARE = ("plants", "analysis", "fmus")
MODULE_STRING = re.compile(r"^(nsomo_cosim|plants|analysis)(\.[A-Za-z_]\w*)*(:[A-Za-z_]\w*)?$")


def layer(name: str) -> str:
    """The layer of a dotted module name: the longest of RANK's packages it lies in (or a bare folder name)."""
    name = name.split(":")[0]
    for pkg in sorted(RANK, key=len, reverse=True):
        if name == pkg or name.startswith(pkg + "."):
            return pkg
    return name.split(".")[0]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    parts = [*INSTALLED[parts[0]].split("."), *parts[1:]]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def violations(src: str, module: str, is_package: bool = False) -> list[str]:
    """Upward imports, bare folder imports and cross-layer module strings in one module's source."""
    me = layer(module)
    out = []
    for node in ast.walk(ast.parse(src)):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")[: len(module.split(".")) - node.level + (1 if is_package else 0)]
                targets = [".".join(base + ([node.module] if node.module else []))]
            else:
                targets = [node.module or ""]
            targets += [f"{targets[0]}.{a.name}" for a in node.names]  # from pkg import submodule
        for t in targets:
            if t.split(".")[0] in BARE:
                out.append(f"line {node.lineno}: imports {t} (not an installed name; nsomo_cosim.{t} is)")
            if layer(t) in RANK and RANK[layer(t)] > RANK[me]:
                out.append(f"line {node.lineno}: imports {t} (a higher layer)")
            if (t == "nsomo_cosim.fmus" or t.startswith("nsomo_cosim.fmus.")) and module != "nsomo_cosim.resources":
                out.append(f"line {node.lineno}: imports fmus (only nsomo_cosim.resources finds the C sources)")
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and MODULE_STRING.match(node.value):
            if layer(node.value) != me:
                out.append(f"line {node.lineno}: names {node.value!r} (a module of another layer) in a string")
    return out


def _sources():
    for pkg in INSTALLED:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def test_no_upward_or_cross_layer_dependency():
    bad = {}
    for f in _sources():
        v = violations(f.read_text(), _module_name(f), f.name == "__init__.py")
        if v:
            bad[str(f.relative_to(ROOT))] = v
    assert not bad, bad


def test_config_files_name_no_module():
    for f in sorted(ROOT.glob("*/**/*.toml")):
        if ".venv" in f.parts:
            continue
        for line in f.read_text().splitlines():
            for value in re.findall(r'"([^"]*)"', line.split("#")[0]):
                assert not MODULE_STRING.match(value), f"{f.relative_to(ROOT)} names module {value!r}"


@pytest.mark.parametrize("src, module, bad", [
    ("import nsomo_cosim.analysis.cli", "nsomo_cosim.bench", True),
    ("from nsomo_cosim.plants.two_link import TwoLinkPlant", "nsomo_cosim.x", True),
    ("from nsomo_cosim.analysis.panda_log import load", "nsomo_cosim.plants.panda.scenarios", True),
    ("from plants.two_link import TwoLinkPlant", "nsomo_cosim.analysis.cli", True),
    ("import analysis.cli", "nsomo_cosim.analysis.x", True),
    ("from nsomo_cosim import fmus", "nsomo_cosim.blocks", True),
    ("from nsomo_cosim import analysis", "nsomo_cosim.plants.two_link", True),
    ("PLUGINS = ['nsomo_cosim.analysis.cli:register']", "nsomo_cosim.cli", True),
    ("x = importlib.import_module('nsomo_cosim.plants.two_link')", "nsomo_cosim.y", True),
    ("x = importlib.import_module('plants.two_link')", "nsomo_cosim.analysis.y", True),
    ("from ..panda_scenarios import run", "nsomo_cosim.analysis.scenarios", False),
    ("from nsomo_cosim.master import Master", "nsomo_cosim.analysis.cli", False),
    ("from nsomo_cosim.plants.two_link import TwoLinkPlant", "nsomo_cosim.analysis.scenarios.two_dof", False),
    ("from .. import observers", "nsomo_cosim.fmu.cache", False),
    ("from ..plant import PandaPlant", "nsomo_cosim.plants.panda.loop", False),
    ('"""Mentions plants in prose."""', "nsomo_cosim.z", False),
])
def test_the_rule_catches_what_it_names(src, module, bad):
    assert bool(violations(src, module)) is bad


def test_every_function_and_class_is_referenced():
    """Dead code check: every function, method and class defined in the three layers is named somewhere
    else (code, tests, examples, scenario files or the C sources), not only at its definition or in
    ``__all__``. Dunder methods are called by Python itself and are exempt."""
    root = Path(__file__).resolve().parents[1]
    layers = [p for d in ("nsomo_cosim", "plants", "analysis") for p in (root / d).rglob("*.py")]
    readers = layers + list((root / "tests").rglob("*.py")) + list((root / "examples").rglob("*.py"))
    extra = [*root.glob("*.toml"), *(root / "analysis").rglob("*.toml"), *(root / "fmus").rglob("*.c")]
    words = collections.Counter()
    quoted = collections.Counter()
    for p in readers + extra:
        s = p.read_text()
        words.update(re.findall(r"[A-Za-z_]\w*", s))
        quoted.update(re.findall(r"\"([A-Za-z_]\w*)\"", s))
    defined = collections.Counter()
    where = {}
    for p in layers:
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                defined[node.name] += 1
                where.setdefault(node.name, f"{p.relative_to(root)}:{node.lineno}")
    dead = sorted(where[n] + " " + n for n in defined
                  if not (n.startswith("__") and n.endswith("__")) and words[n] - defined[n] - quoted[n] <= 0)
    assert not dead, "defined but never referenced: " + ", ".join(dead)


def _imports(src: str, module: str, is_package: bool, known: set) -> set:
    """The package modules ``module`` imports, at module level or inside a function (a lazy import is an
    edge too)."""
    out = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")[: len(module.split(".")) - node.level + (1 if is_package else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        for t in names:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != module:
                out.add(t)
    return out


def import_cycles(graph: dict) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return sorted(found)


def test_no_import_circle():
    """No module of the three packages reaches itself through imports, lazy ones (inside a function) included."""
    files = {_module_name(f): f for f in _sources()}
    graph = {m: _imports(f.read_text(), m, f.name == "__init__.py", set(files)) for m, f in files.items()}
    assert import_cycles(graph) == []


def test_the_cycle_finder_finds_a_lazy_circle():
    g = {"a": _imports("def f():\n    from .b import x\n", "p.a", False, {"p.a", "p.b"}),
         "b": _imports("from .a import y\n", "p.b", False, {"p.a", "p.b"})}
    assert import_cycles({k: {v.split(".")[-1] for v in vs} for k, vs in g.items()}) == [["a", "b"]]
