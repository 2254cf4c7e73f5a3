"""The package's shape: its import graph has no cycle, and dependencies point one way: config ->
envs + algorithms (with their fast kernels) -> training -> studies and the CLI."""

import ast
from pathlib import Path

import arise

PACKAGE = Path(arise.__file__).parent
# a layer may import only from the layers before it (and itself); top-level utilities are below them all
LAYERS = ["envs", "fast", "algos", "training", "studies"]
BELOW_ALL = {"config", "errors", "runtime", "durable", "replay", "presets", "policies"}


def import_graph() -> dict[str, set[str]]:
    """Every arise module and the arise modules it imports anywhere (type-checking and function-level imports
    included: a cycle there is a cycle of meaning, and a lazy import only hides it)."""
    modules = {".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__"): p
               for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        imported = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "arise":
                imported |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                             for a in node.names}
            elif isinstance(node, ast.Import):
                imported |= {a.name for a in node.names if a.name.split(".")[0] == "arise"}
        # a module's own package (its __init__) is not a dependency on itself
        graph[name] = {m for m in imported if m in modules and m != name and not name.startswith(m + ".")}
    return graph


def test_the_import_graph_has_no_cycle() -> None:
    graph, done, path = import_graph(), set(), []

    def visit(module: str) -> None:
        if module in path:
            raise AssertionError("import cycle: " + " -> ".join([*path[path.index(module):], module]))
        if module in done:
            return
        path.append(module)
        for dependency in sorted(graph[module]):
            visit(dependency)
        path.pop()
        done.add(module)

    for module in sorted(graph):
        visit(module)


def layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYERS else None


def test_dependencies_point_one_way() -> None:
    against = []
    for module, imported in import_graph().items():
        if (own := layer(module)) is None:
            continue
        allowed = set(LAYERS[:LAYERS.index(own) + 1])
        against += [f"{module} imports {m}" for m in imported
                    if (other := layer(m)) is not None and other not in allowed]
        against += [f"{module} imports {m}" for m in imported
                    if layer(m) is None and m.split(".")[1] not in BELOW_ALL and m != "arise"]
    assert not against, against
