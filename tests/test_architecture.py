"""The layering holds: sub-packages in layers, no import cycle, no Jupyter in lmag_core, no torch where it is not
needed, and files and functions short enough to read."""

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
    assert "lmag_core.training.loop" in graph and "lmag_core.training.runs" in graph["lmag_core.training.loop"]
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
    light = ("training/runs.py", "env/policy.py", "env/totals.py", "policies/catalog.py", "policies/shipped.py",
             "env/rewards.py", "config.py", "grid/runner.py")
    for module in light:
        assert "torch" not in imports_of(module), module


# Bottom to top: a unit (a sub-package, or a module at the top of lmag_core) imports only units of its own
# layer or below. Shared vocabulary (the state schema, actions, rewards, the Policy interface, the season
# tally, the baselines) lives in env/, below every layer that reads it.
LAYERS = (
    ("errors", "arguments", "config", "report", "variables"),  # errors, argument checks, typed config, stamps and
    # tables, the state schema (DSSAT's outputs are parsed into it)
    ("dssat",),  # the crop model behind plain Python: files, runs, outputs
    ("env",),  # the season: sites, simulator, schema, actions, rewards, policies' interface, baselines, the Gym env
    ("text",),  # states as sentences and token ids
    ("agents",),  # Q-networks, the Agent policies, the DQN update and its config, replay, exploration
    ("training",),  # the loop, sessions, checkpoints, the background evaluator, the run folder
    ("policies",),  # policies by name, schedules and their search, the shipped registry
    ("evaluation",),  # policy tables by name
    ("results",),  # committed results and the paper's, read as tables
    ("grid",),  # experiment grids on Ray
    ("season", "docs", "cli"),  # the notebooks' season stepper, environment.md, the command line
)
MAX_TOP_LEVEL_MODULES = 10
MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 80


def unit_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None  # lmag_core itself (the re-exports) is above every unit


def test_sub_packages_form_layers():
    layer = {unit: i for i, units in enumerate(LAYERS) for unit in units}
    units = {unit_of(m) for m in import_graph()} - {None}
    assert units == set(layer), f"units not placed in a layer: {units ^ set(layer)}"
    upward = sorted(f"{m} -> {t}" for m, ts in import_graph().items() for t in ts
                    if unit_of(m) and unit_of(t) and layer[unit_of(t)] > layer[unit_of(m)])
    assert not upward, "imports from a lower layer to a higher one:\n" + "\n".join(upward)
    # units in one layer do not import each other
    sideways = sorted(f"{m} -> {t}" for m, ts in import_graph().items() for t in ts
                      if unit_of(m) and unit_of(t) and unit_of(m) != unit_of(t)
                      and layer[unit_of(t)] == layer[unit_of(m)] and layer[unit_of(m)] > 0)
    assert not sideways, "imports between units of one layer:\n" + "\n".join(sideways)


def test_lmag_core_top_level_is_small():
    modules = sorted(p.name for p in ROOT.glob("*.py"))
    assert len(modules) <= MAX_TOP_LEVEL_MODULES, f"{len(modules)} modules at the top of lmag_core: {modules}"


def test_files_and_functions_are_short():
    long_files, long_functions = [], []
    for folder in (ROOT, ROOT.parent / "lab"):
        for path in folder.rglob("*.py"):
            text = path.read_text()
            if text.count("\n") > MAX_FILE_LINES:
                long_files.append(f"{path.relative_to(ROOT.parent)}: {text.count(chr(10))} lines")
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    length = node.end_lineno - node.lineno + 1
                    if length > MAX_FUNCTION_LINES:
                        long_functions.append(f"{path.relative_to(ROOT.parent)}:{node.lineno} {node.name}: {length}")
    assert not long_files, f"files over {MAX_FILE_LINES} lines: {long_files}"
    assert not long_functions, f"functions over {MAX_FUNCTION_LINES} lines: {long_functions}"
