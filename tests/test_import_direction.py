"""Imports between the four packages point one way: core <- runtime <- training <- exporters <- commands.

    lisan_deploy (core)      every lisan_deploy module outside the other three and the command modules:
                             imports only core
    lisan_deploy.runtime     imports core and runtime
    lisan_deploy.training    imports core, runtime and training, never exporters
    lisan_deploy.exporters   imports core, runtime, training and exporters
    command modules          the top layer: import anything; only command modules import them

The walk reads every production module's source with `ast`: imports at module level and inside
functions, relative imports resolved against the importing module, and the modules a package's lazy
API (`lisan_deploy.lazy.lazy_api`) maps its names to. Nothing is imported, so the test needs no torch.
"""

from __future__ import annotations

import ast
import tomllib
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CORE, RUNTIME = "lisan_deploy", "lisan_deploy.runtime"
TRAINING, EXPORTERS = "lisan_deploy.training", "lisan_deploy.exporters"
COMMANDS = "command modules"
ALLOWED = {
    CORE: {CORE},
    RUNTIME: {CORE, RUNTIME},
    TRAINING: {CORE, RUNTIME, TRAINING},
    EXPORTERS: {CORE, RUNTIME, TRAINING, EXPORTERS},
    COMMANDS: {CORE, RUNTIME, TRAINING, EXPORTERS, COMMANDS},
}

# The command modules, the top layer: each module named here and every module below it.
COMMAND_MODULES = frozenset({"lisan_deploy.cli"})

KNOWN_VIOLATIONS: frozenset[tuple[str, str]] = frozenset()  # (importer, imported) allowed against the rule: none


def is_command(module: str) -> bool:
    return any(module == name or module.startswith(name + ".") for name in COMMAND_MODULES)


def package(module: str) -> str:
    """The package `module` belongs to: runtime, training and exporters are everything under their names,
    command modules included; core is the rest of lisan_deploy but the command modules."""
    for name in (RUNTIME, TRAINING, EXPORTERS):
        if module == name or module.startswith(name + "."):
            return name
    return COMMANDS if is_command(module) else CORE


def layer(module: str) -> str:
    return COMMANDS if is_command(module) else package(module)


def production_modules() -> dict[str, Path]:
    """Every module of the installed packages, by dotted name: pyproject.toml's package-dir maps each
    package to its folder."""
    folders = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    modules = {}
    for top, folder in folders.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join([top, *parts])] = path
    return modules


def imported_modules(name: str, source: str, is_package: bool, known: set[str]) -> list[tuple[str, int]]:
    """(module, line) for every lisan_deploy module that the module `name` imports, anywhere in it.
    `from P import x` names the module P.x where that is a module (of `known`), and P itself, whose
    __init__ runs first."""
    tree = ast.parse(source)
    parent = (name if is_package else name.rpartition(".")[0]).split(".")  # what "." names

    def resolve(level: int, module: str | None) -> str:
        if not level:
            return module or ""
        return ".".join(parent[: len(parent) - (level - 1)] + ([module] if module else []))

    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = resolve(node.level, node.module)
            found.append((base, node.lineno))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if sub in known:
                    found.append((sub, node.lineno))
    found += _lazy_api_modules(tree, resolve)
    return [(m, line) for m, line in found if m == "lisan_deploy" or m.startswith("lisan_deploy.")]


def _lazy_api_modules(tree: ast.Module, resolve) -> list[tuple[str, int]]:
    """The modules of `lazy_api(__name__, API)`: API a module-level dict literal of name -> module."""
    dicts = {target.id: node.value for node in tree.body if isinstance(node, ast.Assign)
             for target in node.targets if isinstance(target, ast.Name) and isinstance(node.value, ast.Dict)}
    found = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "lazy_api" and len(node.args) == 2
                and isinstance(node.args[1], ast.Name) and node.args[1].id in dicts):
            for value in dicts[node.args[1].id].values:
                if isinstance(value, ast.Constant) and isinstance(value.value, str):
                    target = value.value
                    level = len(target) - len(target.lstrip("."))
                    found.append((resolve(level, target.lstrip(".") or None), value.lineno))
    return found


def import_edges() -> list[tuple[str, str, str]]:
    """(importer, imported, 'file:line') for every import of a lisan_deploy module by a production module."""
    modules = production_modules()
    known = set(modules)
    edges = []
    for name, path in modules.items():
        for imported, line in imported_modules(name, path.read_text(), path.name == "__init__.py", known):
            edges.append((name, imported, f"{path.relative_to(ROOT)}:{line}"))
    return edges


def test_the_walk_finds_every_package():
    layers = {layer(name) for name in production_modules()}
    assert layers == set(ALLOWED), layers


def test_the_walk_reads_imports_in_functions_relative_imports_and_lazy_apis():
    known = {"lisan_deploy.training.actor", "lisan_deploy.training.neurons", "lisan_deploy.exporters.onnx_int"}
    source = (
        "import numpy\n"
        "from lisan_deploy.training import actor, build_actor\n"
        "from .neurons import NeuronParams\n"
        "from .. import __version__\n"
        "from ..exporters import onnx_int\n"
        "def f():\n"
        "    from lisan_deploy.runtime.engine import Engine\n"
        "    import lisan_deploy.netlist\n"
        "_API = {'build_actor': '.actor', 'quantize_actor': 'lisan_deploy.fixedpoint.quantize'}\n"
        "__getattr__, __dir__ = lazy_api(__name__, _API)\n")
    found = {m for m, _ in imported_modules("lisan_deploy.training.bit_true", source, False, known)}
    assert found == {"lisan_deploy.training", "lisan_deploy.training.neurons",
                     "lisan_deploy", "lisan_deploy.exporters",
                     "lisan_deploy.exporters.onnx_int", "lisan_deploy.runtime.engine", "lisan_deploy.netlist",
                     "lisan_deploy.training.actor", "lisan_deploy.fixedpoint.quantize"}
    # in a package's __init__, "." is the package itself
    found = {m for m, _ in imported_modules("lisan_deploy.training", source, True, known)}
    assert "lisan_deploy.training.neurons" in found and "lisan_deploy.exporters.onnx_int" in found
    assert layer("lisan_deploy.cli") == layer("lisan_deploy.cli.export") == COMMANDS
    assert layer("lisan_deploy.fixedpoint.quantize") == CORE and layer("lisan_deploy.training") == TRAINING


def test_imports_point_from_the_top_layer_down():
    wrong = [f"{where}: {importer} ({layer(importer)}) imports {imported} ({layer(imported)})"
             for importer, imported, where in import_edges()
             if layer(imported) not in ALLOWED[layer(importer)] and (importer, imported) not in KNOWN_VIOLATIONS]
    assert not wrong, "imports against the direction of the packages:\n" + "\n".join(wrong)


def test_no_cycle_between_the_packages():
    """A command module named under runtime, training or exporters would count in that package
    (`package`): if it imported training while training imported exporters, that is a cycle."""
    graph = defaultdict(set)
    for importer, imported, _ in import_edges():
        if package(importer) != package(imported) and (importer, imported) not in KNOWN_VIOLATIONS:
            graph[package(importer)].add(package(imported))

    def cycle_from(node: str, path: list[str]) -> list[str] | None:
        for nxt in sorted(graph[node]):
            if nxt in path:
                return path[path.index(nxt):] + [nxt]
            found = cycle_from(nxt, path + [nxt])
            if found:
                return found
        return None

    for start in sorted(graph):
        cycle = cycle_from(start, [start])
        assert cycle is None, "packages import each other: " + " -> ".join(cycle)
