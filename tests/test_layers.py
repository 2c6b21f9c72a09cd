"""The import graph goes one way (README, "Layers"): no circle, no import from a lower layer to
a higher one, no core that imports Zenoh, a node, the runtime or another service.

Read from the source with ``ast`` (nothing is imported), so it checks every module, also ones
no test happens to load.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("contracts", "services", "plant_fmu", "leadthrough", "bench")
SERVICE_SHARED = ("common", "runtime")


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = p
    return out


MODULES = _modules()


def _imports(path: Path, name: str) -> set[str]:
    """Every module ``path`` imports (absolute names; relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)  # `from pkg import module`
    return out


def _internal(imported: set[str]) -> set[str]:
    """The project modules among ``imported`` (``a.b.C`` -> the module ``a.b``)."""
    found = set()
    for name in imported:
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        if name:
            found.add(name)
    return found


GRAPH = {m: _internal(_imports(p, m)) - {m} for m, p in MODULES.items()}


#: a service's modules that run on a Node (layer 5): its node, and the position controller's
#: servo cycle, which its node or the plant's process (servo: in_plant) runs
NODE_LEVEL = ("node", "loop")


def layer(module: str) -> int:
    """0 contracts; 1 ground floor; 2 the FMU model; 3 service cores and drivers; 4 the runtime;
    5 nodes and the launcher; 6 the application; 7 benchmarks."""
    top, _, rest = module.partition(".")
    if top == "contracts":
        return 0
    if top == "plant_fmu":
        return 2
    if top == "leadthrough":
        return 6
    if top == "bench":
        return 7
    if not rest:
        return 1  # the services package itself
    svc, _, sub = rest.partition(".")
    if svc == "common":
        return 1
    if svc == "runtime":
        return 4
    if svc == "launcher":
        return 5
    return 5 if sub in NODE_LEVEL else 3


def service_of(module: str) -> str | None:
    """The service a module belongs to (None: not part of one service)."""
    parts = module.split(".")
    if parts[0] != "services" or len(parts) < 2 or parts[1] in (*SERVICE_SHARED, "launcher"):
        return None
    return parts[1]


def test_the_layers_cover_every_module() -> None:
    assert "services.impedance.core" in MODULES and "leadthrough.cli" in MODULES
    assert {layer(m) for m in MODULES} == set(range(8))


def test_no_import_goes_up_a_layer() -> None:
    bad = [
        f"{m} (layer {layer(m)}) imports {d} (layer {layer(d)})"
        for m, deps in GRAPH.items()
        for d in deps
        if layer(d) > layer(m)
    ]
    assert not bad, "\n".join(bad)


def test_no_service_knows_another() -> None:
    bad = [
        f"{m} imports {d}"
        for m, deps in GRAPH.items()
        for d in deps
        if service_of(m) is not None and service_of(d) is not None and service_of(d) != service_of(m)
    ]
    assert not bad, "\n".join(bad)


def test_the_fmu_model_stands_below_the_services() -> None:
    """plant_fmu takes a robot model by its shape (``plant_fmu.plant.RobotModel``): it imports
    nothing from ``services`` or ``leadthrough``, so the FMU builds and runs on its own."""
    bad = [
        f"{m} imports {d}"
        for m, deps in GRAPH.items()
        if m.partition(".")[0] == "plant_fmu"
        for d in deps
        if d.partition(".")[0] in ("services", "leadthrough")
    ]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", sorted(m for m in MODULES if layer(m) == 3))
def test_cores_import_no_zenoh_node_or_runtime(module: str) -> None:
    imported = _imports(MODULES[module], module)
    assert not any(i == "zenoh" or i.startswith("zenoh.") for i in imported), f"{module} imports zenoh"
    reach = GRAPH[module]
    assert not [d for d in reach if layer(d) >= 4], f"{module} imports {sorted(d for d in reach if layer(d) >= 4)}"


def test_no_import_circle() -> None:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH[v]:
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
                circles.append(sorted(comp))

    for m in GRAPH:
        if m not in index:
            visit(m)
    assert not circles, f"import circles: {circles}"


def test_the_checker_sees_a_bad_import(tmp_path: Path) -> None:
    """The checks above can fail: a core importing Zenoh and a node is caught."""
    p = tmp_path / "core.py"
    p.write_text("import zenoh\nfrom services.runtime.node import Node\nfrom ..position import core\n")
    imported = _imports(p, "services.impedance.core")
    assert "zenoh" in imported
    deps = _internal(imported)
    assert "services.runtime.node" in deps and layer("services.runtime.node") > layer("services.impedance.core")
    assert "services.position.core" in deps and service_of("services.position.core") != "impedance"
