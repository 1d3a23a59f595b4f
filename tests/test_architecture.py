"""The layering holds: no import cycle in lmag_core, no Jupyter in lmag_core, no torch where it is not needed."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "lmag_core"


def import_graph() -> dict[str, set[str]]:
    """Module -> the lmag_core modules it imports anywhere (function bodies included)."""
    modules = {}
    for path in ROOT.rglob("*.py"):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    graph = {}
    for name, path in modules.items():
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = ".".join(package[: len(package) - node.level + 1]) if node.level else ""
                module = ".".join(x for x in (base, node.module or "") if x)
                found = [module] + [f"{module}.{a.name}" for a in node.names]
            else:
                continue
            targets |= {t for t in found if t in modules and t != name}
        graph[name] = targets
    return graph


def test_no_import_cycle_in_lmag_core():
    graph = import_graph()
    assert "lmag_core.training" in graph and "lmag_core.runs" in graph["lmag_core.training"]
    # a package's __init__ re-exports its children: a child importing its own package is not a cycle
    edges = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in graph.items()}
    state: dict[str, int] = {}

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for target in sorted(edges[module]):
            assert state.get(target) != 1, "import cycle: " + " -> ".join([*path, module, target])
            if target not in state:
                visit(target, [*path, module])
        state[module] = 2

    for module in sorted(edges):
        if module not in state:
            visit(module, [])


def imports_of(module: str) -> set[str]:
    tree = ast.parse((ROOT / module).read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names.add((node.module or "").split(".")[0])
    return names


def test_lmag_core_never_imports_jupyter_and_light_modules_skip_torch():
    for path in ROOT.rglob("*.py"):
        found = imports_of(str(path.relative_to(ROOT))) & {"IPython", "ipywidgets", "plotly", "anywidget"}
        assert not found, f"{path} imports {found}"
    for light in ("runs.py", "policy.py", "totals.py", "catalog.py", "shipped.py", "rewards.py", "config.py"):
        assert "torch" not in imports_of(light), light
