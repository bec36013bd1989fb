"""The packages' layers, read from the source: every import points down (vital_nodes -> vital ->
sim_bridge, and inside vital io -> data -> interchange -> models -> training -> eval -> bench -> cli), no module
imports itself round a circle, none hides a project import inside a function but the command
line's (which keeps `vital --help` from loading torch), and only vital_nodes imports rclpy."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim_bridge", "vital", "vital_nodes")
# lower first; a module may import its own layer and those before it
LAYERS = ("sim_bridge", "vital.io", "vital.data", "vital.interchange", "vital.models", "vital.training", "vital.eval", "vital.bench",
          "vital.cli", "vital_nodes")
LAZY_ALLOWED = ("vital.cli", "vital_nodes.cli")  # commands import what they run when they run


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def sources() -> dict[str, Path]:
    return {module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


MODULES = sources()


def layer(module: str) -> int | None:
    """The index of ``module``'s layer; None for the vital package itself (its __init__: the
    thread wait policy), which every part of vital may use."""
    if module == "vital.__main__":  # ``python -m vital``: the command line
        module = "vital.cli"
    for i, prefix in reversed(list(enumerate(LAYERS))):
        if module == prefix or module.startswith(prefix + "."):
            return i
    return None


def import_source(node: ast.ImportFrom, module: str, path: Path) -> str:
    """The absolute module a ``from ... import`` of ``module`` (the file ``path``) reads from."""
    if not node.level:
        return node.module or ""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    base = package.split(".")[: len(package.split(".")) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def imports(module: str, path: Path):
    """(imported project module, line, inside a function) for every import statement of the file."""
    tree = ast.parse(path.read_text())
    in_function = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            in_function.update(id(n) for n in ast.walk(node) if n is not node)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            source = import_source(node, module, path)
            # `from package import module` imports the module; `from module import name`, the module
            targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in MODULES else source for a in node.names]
        else:
            continue
        for target in targets:
            if target.split(".")[0] in PACKAGES or target.split(".")[0] == "rclpy":
                yield target, node.lineno, id(node) in in_function


def edges():
    return [(module, target, line, lazy) for module, path in MODULES.items()
            for target, line, lazy in imports(module, path)]


def test_the_source_tree_is_read():
    """The scan sees the packages (a test that found no modules would pass anything)."""
    assert {"vital.io.bags", "vital.models.policies.base", "vital.training.train", "vital_nodes.sim_node",
            "sim_bridge.lab"} <= set(MODULES)
    assert len(edges()) > 100


def upward(edge_list) -> list[str]:
    found = []
    for module, target, line, _ in edge_list:
        if target.split(".")[0] == "rclpy":
            continue
        here, there = layer(module), layer(target)
        if there is None:  # the vital package: for vital's own modules and the nodes
            if module.split(".")[0] == "sim_bridge":
                found.append(f"{module}:{line} imports {target}")
            continue
        if here is None or there > here:
            found.append(f"{module}:{line} imports {target} ({LAYERS[there]} is above "
                         f"{LAYERS[here] if here is not None else module})")
    return found


def test_every_import_points_down_the_layers():
    found = upward(edges())
    assert not found, "\n".join(found)


def test_only_the_nodes_import_rclpy():
    found = [f"{module}:{line}" for module, target, line, _ in edges()
             if target.split(".")[0] == "rclpy" and not module.startswith("vital_nodes")]
    assert not found, found


def circles(edge_list) -> list[str]:
    graph: dict[str, set[str]] = {}
    for module, target, _, _ in edge_list:
        if target in MODULES and target != module:
            graph.setdefault(module, set()).add(target)
    # a package's __init__ importing its own modules is how packages work, not a circle
    graph = {m: {t for t in ts if not m.startswith(t + ".")} for m, ts in graph.items()}
    state: dict[str, int] = {}
    found = []

    def visit(module: str, trail: list[str]) -> None:
        state[module] = 1
        for target in sorted(graph.get(module, ())):
            if state.get(target) == 1:
                found.append(" -> ".join(trail[trail.index(target):] + [target]) if target in trail else target)
            elif not state.get(target):
                visit(target, trail + [target])
        state[module] = 2

    for module in sorted(graph):
        if not state.get(module):
            visit(module, [module])
    return found


def test_no_import_circle():
    found = circles(edges())
    assert not found, "\n".join(found)


def test_no_project_import_hides_inside_a_function():
    hidden = [f"{module}:{line} imports {target}" for module, target, line, lazy in edges()
              if lazy and target.split(".")[0] in PACKAGES
              and not any(module == p or module.startswith(p + ".") for p in LAZY_ALLOWED)]
    assert not hidden, "\n".join(hidden)


def test_the_checks_catch_an_upward_import_and_a_circle():
    """The checks themselves, on made-up imports (today's tree has none to catch)."""
    assert upward([("vital.data.dataset", "vital.training.train", 3, False)])
    assert upward([("sim_bridge.lab", "vital", 3, False)])
    assert not upward([("vital.training.train", "vital.data.dataset", 3, False), ("vital_nodes.sim_node", "vital", 1, False)])
    made_up = [("vital.eval.demo", "vital.eval.reproduce", 1, False), ("vital.eval.reproduce", "vital.eval.evaluate", 1, True),
               ("vital.eval.evaluate", "vital.eval.demo", 1, False)]
    assert circles(made_up) == ["vital.eval.demo -> vital.eval.reproduce -> vital.eval.evaluate -> vital.eval.demo"]
    assert not circles(made_up[:2])


def test_every_name_imported_from_a_project_module_exists():
    """Each ``from <project module> import name`` in the packages and in the scripts of bench/ and docs/
    names something that module has: the command line's imports run only when their command does, and
    the scripts only when someone reruns an analysis, so nothing else would catch a stale one."""
    import importlib

    missing = []
    scripts = {f"script {p.relative_to(ROOT)}": p for folder in ("bench", "docs") for p in (ROOT / folder).rglob("*.py")}
    assert scripts, "no scripts found under bench/ and docs/"
    for module, path in {**MODULES, **scripts}.items():
        if module.startswith("vital_nodes") and module != "vital_nodes.cli":
            continue  # the nodes import rclpy; their imports run in every node test
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom):
                continue
            source = import_source(node, module, path)
            if source.split(".")[0] not in PACKAGES:
                continue
            imported = importlib.import_module(source)
            for alias in node.names:
                if not hasattr(imported, alias.name) and f"{source}.{alias.name}" not in MODULES:
                    missing.append(f"{module}:{node.lineno}: {source} has no {alias.name}")
    assert not missing, "\n".join(missing)
