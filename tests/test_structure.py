"""The layout rules of both packages, read from the source: imports run one way, private names
stay in their package, and argparse lives only in command-line modules."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("relgraph", "relgraph_vision")
# The modules that may use argparse: the two command lines and the subcommands.
CLI_MODULES = ("relgraph.cli", "relgraph_vision.cli", "relgraph_vision.commands")


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of both packages."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


MODULES = _modules()


def _package_of(module: str) -> str:
    """The package a module belongs to (a package's ``__init__`` belongs to itself)."""
    path = MODULES[module]
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _imports(module: str) -> list[tuple[str, str | None, int]]:
    """(imported module, imported name or None, line) for every import in ``module``, those
    inside functions included, relative imports resolved."""
    tree = ast.parse(MODULES[module].read_text(), filename=str(MODULES[module]))
    package = _package_of(module)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((alias.name, None, node.lineno) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            out.extend((source, alias.name, node.lineno) for alias in node.names)
    return out


def _target(source: str, name: str | None) -> str | None:
    """The project module an import reaches: ``from a import b`` reaches ``a.b`` if that is a
    module, else ``a``."""
    if name is not None and f"{source}.{name}" in MODULES:
        return f"{source}.{name}"
    return source if source in MODULES else None


def _graph() -> nx.DiGraph:
    graph = nx.DiGraph()
    graph.add_nodes_from(MODULES)
    for module in MODULES:
        for source, name, _ in _imports(module):
            target = _target(source, name)
            # a package's __init__ importing its own submodules is how it hands names on
            if target and target != module and not target.startswith(module + "."):
                graph.add_edge(module, target)
    return graph


def test_the_rules_see_both_packages() -> None:
    """The checks below read every module (so an empty walk cannot pass them)."""
    assert "relgraph._scene" in MODULES and "relgraph_vision.model" in MODULES
    assert _graph().number_of_edges() > 100


def test_no_import_cycle() -> None:
    """No module imports itself back through others, counting imports inside functions; a
    package's own ``__init__`` (which only re-exports) is left out of the cycle search."""
    graph = _graph()
    inits = [m for m in MODULES if MODULES[m].name == "__init__.py"]
    graph.remove_nodes_from(inits)
    cycles = list(nx.simple_cycles(graph, length_bound=12))
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c + [c[0]]) for c in cycles)


def test_no_private_name_crosses_a_package() -> None:
    """A name or module starting with an underscore is imported only from inside its own
    package (``relgraph_vision.sim.physics`` may import ``relgraph_vision.sim._camera``;
    ``relgraph_vision.sim.flat`` may not import ``relgraph_vision._boxes``)."""
    bad = []
    for module in MODULES:
        here = _package_of(module)
        for source, name, line in _imports(module):
            if not source.startswith(PACKAGES):
                continue
            target = _target(source, name) or source
            parts = target.split(".")
            private = [i for i, part in enumerate(parts) if part.startswith("_")]
            if name and name.startswith("_") and target == source:
                owner = source if MODULES.get(source, Path()).name == "__init__.py" else None
                owner = owner or source.rpartition(".")[0]
                if owner != here:
                    bad.append(f"{module}:{line} imports {name} from {source}")
                continue
            if private:
                owner = ".".join(parts[: private[0]])
                if owner != here:
                    bad.append(f"{module}:{line} imports {target}")
    assert not bad, "\n".join(bad)


def test_argparse_only_in_command_line_modules() -> None:
    """Library modules take typed arguments; argparse is imported only by the CLIs."""
    users = [
        module
        for module in MODULES
        for source, _, _ in _imports(module)
        if source == "argparse" and not module.startswith(CLI_MODULES)
    ]
    assert not users, f"argparse imported by library modules: {sorted(set(users))}"


def test_the_core_never_imports_torch_or_the_vision_half() -> None:
    """relgraph stays pure Python: no torch, torchvision, cv2 or relgraph_vision import."""
    heavy = ("torch", "torchvision", "cv2", "relgraph_vision", "pybullet")
    bad = [
        f"{module} imports {source}"
        for module in MODULES
        if module.startswith("relgraph.") or module == "relgraph"
        for source, _, _ in _imports(module)
        if source.split(".")[0] in heavy
    ]
    assert not bad, bad


@pytest.mark.parametrize("rule", ["cycle", "private"])
def test_the_rules_catch_what_they_forbid(rule, monkeypatch) -> None:
    """A planted cycle or private import is reported (the checks are not vacuous)."""
    planted = {
        "cycle": ("relgraph._types", "from relgraph._scene import Scene\n"),
        "private": ("relgraph_vision.sim.flat", "from relgraph_vision._boxes import _x\n"),
    }[rule]
    module, line = planted
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: _read(self, module, line))
    check = test_no_import_cycle if rule == "cycle" else test_no_private_name_crosses_a_package
    with pytest.raises(AssertionError):
        check()


_REAL_READ = Path.read_text


def _read(path: Path, module: str, line: str) -> str:
    text = _REAL_READ(path)
    return line + text if path == MODULES[module] else text
