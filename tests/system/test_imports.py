"""dempar's modules import each other without a cycle: the import graph, lazy imports
inside functions included, is a layering (a module never needs one that needs it)."""

import ast
from pathlib import Path

import dempar

#: the package's source folder, wherever this test file lives
SRC = Path(dempar.__file__).resolve().parent


def _module_name(path: Path) -> str:
    parts = ("dempar",) + path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _type_checking(node: ast.If) -> bool:
    """``if TYPE_CHECKING:``: imports for annotations, never run."""
    return (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING") or (
        isinstance(node.test, ast.Attribute) and node.test.attr == "TYPE_CHECKING")


def _defined(tree: ast.AST) -> set[str]:
    """The names a module's top level binds."""
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                names.update(n.id for n in ast.walk(target) if isinstance(n, ast.Name))
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


def _imports(tree: ast.AST, name: str, package: bool, modules: set[str],
             defined: dict[str, set[str]]) -> set[str]:
    """The dempar modules that module ``name`` imports anywhere in ``tree`` (``defined``:
    the names each package's ``__init__`` binds)."""
    base = name if package else name.rpartition(".")[0]
    found: set[str] = set()
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _type_checking(node):
            stack.extend(node.orelse)
            continue
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = base.split(".")
                root = ".".join(parts[:len(parts) - node.level + 1])
                mod = f"{root}.{node.module}" if node.module else root
            else:
                mod = node.module or ""
            for a in node.names:
                # ``from . import output``: the submodule (also one the build generates, such
                # as _buildinfo); ``from .system import Box``, ``from . import __version__``:
                # the module
                sub = f"{mod}.{a.name}"
                found.add(sub if sub in modules or a.name not in defined.get(mod, {a.name})
                          else mod)
        stack.extend(ast.iter_child_nodes(node))
    return {m for m in found if m in modules and m != name}


def import_graph() -> dict[str, set[str]]:
    """Each dempar module's imports of other dempar modules."""
    files = {_module_name(p): p for p in SRC.rglob("*.py")}
    # the compiled modules import no Python module of dempar
    modules = set(files) | {_module_name(p) for p in SRC.rglob("*.pyx")}
    trees = {name: ast.parse(p.read_text()) for name, p in files.items()}
    defined = {name: _defined(trees[name]) for name, p in files.items() if p.name == "__init__.py"}
    graph = {name: _imports(trees[name], name, p.name == "__init__.py", modules, defined)
             for name, p in files.items()}
    return graph | {m: set() for m in modules - set(files)}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` as a list of modules (first repeated last), or None."""
    state: dict[str, int] = {}          # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return path[path.index(n):] + [n]
            if n not in state and (cycle := visit(n)):
                return cycle
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            return cycle
    return None


def test_the_graph_sees_lazy_and_relative_imports():
    graph = import_graph()
    assert "dempar.lammps" in graph["dempar.run"]          # imported inside a function
    assert {"dempar.output", "dempar.system"} <= graph["dempar.run"]
    assert "dempar.observables" in graph["dempar.system"]  # from . import observables
    # an import for annotations only (under TYPE_CHECKING) never runs
    assert "dempar.system" not in graph["dempar.state"]


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_output_imports_nothing_above_it():
    """Files (VTK, series, checkpoints) are below the scene files and the run driver."""
    above = {"dempar.scenefile", "dempar.run", "dempar.cli", "dempar.scenes", "dempar.bench"}
    assert not import_graph()["dempar.output"] & above
