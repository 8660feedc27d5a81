"""The package's layers: dependencies run one way, and the Taichi-free layers never start Taichi."""
import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "mixerlab"
# settings -> model -> engine -> protocol -> runner/lab -> report -> studies -> cli; analysis (numpy) and io
# (h5py, beside the engine) are side layers. A layer may import only layers of a
# lower rank (or its own).
RANK = {"settings": 0, "model": 1, "analysis": 1, "io": 2, "engine": 2, "protocol": 3, "runner": 4, "lab": 4,
        "report": 5, "studies": 6, "cli": 7}
TAICHI_FREE = ("settings", "io", "analysis", "model", "protocol", "report", "cli")


def _imports(path: Path) -> set[str]:
    """Modules a file imports at run time, at module level or inside functions (absolute names);
    imports for type annotations only (under `if TYPE_CHECKING:`) are not dependencies."""
    names = set()
    todo = [ast.parse(path.read_text())]
    while todo:
        node = todo.pop()
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            todo.extend(node.orelse)
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        todo.extend(ast.iter_child_nodes(node))
    return names


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "mixerlab" and parts[1] in RANK else None


@pytest.mark.parametrize("layer", sorted(RANK))
def test_a_layer_imports_only_layers_below_it(layer):
    wrong = []
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        for module in _imports(path):
            other = _layer(module)
            if other is not None and other != layer and RANK[other] >= RANK[layer]:
                wrong.append(f"{path.relative_to(PACKAGE.parent)} imports {module}")
    assert not wrong, "imports against the layer order:\n" + "\n".join(wrong)


def test_the_app_talks_only_to_the_lab():
    """app/ (the viser pages) imports from the package only mixerlab.lab and its own modules
    (docs/ARCHITECTURE.md): every value a page shows or sets passes the lab's checks."""
    wrong = []
    for path in sorted((PACKAGE.parent / "app").rglob("*.py")):
        for module in _imports(path):
            if module.split(".")[0] == "mixerlab" and module.split(".")[:2] not in (["mixerlab", "lab"], ["mixerlab", "app"]):
                wrong.append(f"{path.relative_to(PACKAGE.parent)} imports {module}")
    assert not wrong, "app/ reaches past mixerlab.lab:\n" + "\n".join(wrong)


def test_the_taichi_free_layers_and_mixerlab_analyze_do_not_start_taichi(tmp_path):
    """Importing every module of the Taichi-free layers, and `mixerlab analyze --help` and a refused
    analyze, leave taichi out of sys.modules (the engine is the only layer that needs it)."""
    modules = [f"mixerlab.{p.relative_to(PACKAGE).with_suffix('').as_posix().replace('/', '.')}".removesuffix(".__init__")
               for layer in TAICHI_FREE for p in sorted((PACKAGE / layer).rglob("*.py")) if p.stem != "__main__"]
    (tmp_path / "not-a-run.h5").write_text("text")
    code = (f"import sys, importlib\nfor m in {modules!r}: importlib.import_module(m)\n"
            "from mixerlab.cli import main\n"
            f"assert main(['analyze', {str(tmp_path / 'not-a-run.h5')!r}]) == 2\n"
            "assert 'taichi' not in sys.modules, sorted(m for m in sys.modules if 'taichi' in m)[:5]\n"
            "print(len(sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(modules) > 30  # the walk found the layers' modules


def test_no_module_is_much_over_400_lines():
    long = {str(p.relative_to(PACKAGE.parent)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > 420}
    assert not long, long


def test_the_readme_layout_table_matches_the_tree():
    """Every folder of the package (and the top-level folders) has a row in README's layout table, and
    every row names a folder that exists."""
    root = PACKAGE.parent
    text = (root / "README.md").read_text()
    table = text[text.index("| folder | what |"):].split("\n\n")[0]
    rows = {line.split("`")[1].rstrip("/") for line in table.splitlines()[2:]}
    tree = {f"mixerlab/{p.name}" for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    tree |= {"kernels", "app", "presets", "tests", "benchmarks", "docs"}
    assert rows == tree


def _modules() -> dict[str, Path]:
    """Every module of the installed package by its name (kernels/ and app/ install as mixerlab.kernels
    and mixerlab.app)."""
    roots = {"mixerlab": PACKAGE, "mixerlab.kernels": PACKAGE.parent / "kernels", "mixerlab.app": PACKAGE.parent / "app"}
    return {f"{package}.{p.relative_to(root).with_suffix('').as_posix().replace('/', '.')}".removesuffix(".__init__"): p
            for package, root in roots.items() for p in root.rglob("*.py")}


def _import_graph() -> dict[str, set[str]]:
    """Each module of the package and the package's modules it names in an import: anywhere in the
    file (in functions and under `if TYPE_CHECKING:` too) and relative imports resolved."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        package = name if path.stem == "__init__" else name.rpartition(".")[0]
        named = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # from . import x, from ..y import z
                    parts = package.split(".")
                    base = ".".join(parts[:len(parts) - node.level + 1] + ([base] if base else []))
                named |= {base} | {f"{base}.{a.name}" for a in node.names}
            elif isinstance(node, ast.Import):
                named |= {a.name for a in node.names}
        graph[name] = {m for m in named if m in modules and m != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = stack[stack.index(v):]
            del stack[stack.index(v):]
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    """No two modules of the package import each other, directly or round a circle: not at module
    level, not inside functions, not for annotations only (a circle is a layering fault either way)."""
    graph = _import_graph()
    assert len(graph) > 80 and graph["mixerlab.engine.simulator"] >= {"mixerlab.kernels.step", "mixerlab.engine.fields"}
    assert "mixerlab.kernels.law" in graph["mixerlab.kernels.walls"]  # a relative import, resolved
    cycles = _cycles(graph)
    assert not cycles, "modules that import each other (round a circle): " + "; ".join(" <-> ".join(c) for c in cycles)
