"""The package's layout: the imports (read with `ast`, every `import` anywhere in a module,
including function-level and TYPE_CHECKING ones) form no cycle, follow the flow

    sources -> sync -> detect -> observations -> graph -> gates -> report

(a module imports only modules of its own stage, of earlier stages, or the shared base), and
name no private (`_name`) attribute of another module."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

PACKAGE = "extcal_graph"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE

# Stages in flow order. A module may import its own stage, any earlier one and BASE; the
# applications at the end (APPS) may import anything. Listed by dotted-name prefix (longest
# prefix wins), so a new module lands in its package's stage.
BASE_EXACT = ("extcal_graph",)  # the package's __init__: __version__ only
BASE = (
    "extcal_graph.errors",
    "extcal_graph.atomic",
    "extcal_graph.geometry",
    "extcal_graph.ground_frame",  # the ground frame's pure maths (up axis, floor frame)
    "extcal_graph.camera",
    "extcal_graph.undistort",
    "extcal_graph.progress",
    "extcal_graph.interrupt",
    "extcal_graph.open3d_loader",
    "extcal_graph.markers",  # the calibration object: read by every stage
)
STAGES: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "sources",
        (
            "extcal_graph.sources",
            # the simulator as a source adapter: rendered image streams and recordings
            "extcal_graph.sim",
        ),
    ),
    ("sync", ("extcal_graph.sync",)),
    ("detect", ("extcal_graph.detect",)),
    (
        "observations",
        (
            # the data types, and the readers of other tools' detections (TagSLAM, AprilTag
            # bags, the detections parquet) that produce observations without images
            "extcal_graph.observations",
            "extcal_graph.collect",  # images + detections + depth -> CameraObservations
            "extcal_graph.collect_parallel",  # the cameras of collect in worker processes
            "extcal_graph.depth_samples",
            # the simulator's direct observations (no rendering) and their fault injection
            "extcal_graph.sim.observations",
            "extcal_graph.sim.moving",
            "extcal_graph.sim.faults",
        ),
    ),
    (
        "graph",
        (
            "extcal_graph.graph",
            "extcal_graph.ground",
            "extcal_graph.floor",
            "extcal_graph.baselines",  # the other solvers, compared with the graph
        ),
    ),
    (
        "gates",
        (
            "extcal_graph.gates",
            # the verdict across runs: are two results consistent under their covariances
            "extcal_graph.compare",
            # checks of one run beside the gates: stillness, identical cameras, depth
            "extcal_graph.checks",
        ),
    ),
    ("report", ("extcal_graph.report",)),
)
APPS = (
    "extcal_graph.pipeline",  # composes the stages
    "extcal_graph.config",  # Hydra config -> every stage's settings
    "extcal_graph.config_checks",  # every value typed and in range before any work
    "extcal_graph.output_guard",  # where the run may write
    "extcal_graph.depth_effect",  # a second solve without depth: what the depth changed
    "extcal_graph.cli",
    "extcal_graph.legacy_cli",
    "extcal_graph.bench",  # benchmarks and evaluation against simulator truth
    "extcal_graph.tools",  # the console scripts extcal-graph-map, -sim, -compare
)

# Known violations, every entry naming one import (empty: the graph/ rewrite removed the last).
# (importing module, imported module, private name)
PRIVATE_IMPORT_ALLOWLIST: set[tuple[str, str, str]] = set()
# (importing module, imported module)
FLOW_ALLOWLIST: set[tuple[str, str]] = set()
CYCLE_ALLOWLIST: set[frozenset[str]] = set()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


MODULES = _modules()


def _resolve(importer: str, is_package: bool, level: int, module: str | None) -> str:
    if level == 0:
        return module or ""
    base = importer.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


@functools.cache
def _imports(name: str) -> list[tuple[str, str | None, int]]:
    """(imported module, imported attribute or None, line) for every import in module `name`."""
    path = MODULES[name]
    tree = ast.parse(path.read_text(), filename=str(path))
    out: list[tuple[str, str | None, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = _resolve(name, path.name == "__init__.py", node.level, node.module)
            for a in node.names:
                sub = f"{mod}.{a.name}"
                # `from pkg import submodule` imports the submodule, not an attribute
                out.append(
                    (sub, None, node.lineno) if sub in MODULES else (mod, a.name, node.lineno)
                )
    return [(m, a, ln) for m, a, ln in out if m == PACKAGE or m.startswith(PACKAGE + ".")]


@functools.cache
def _graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports (a package's __init__ is an edge only when it
    is imported itself; importing a submodule does not count its parents)."""
    edges: dict[str, set[str]] = {}
    for name in MODULES:
        targets = set()
        for mod, _, _ in _imports(name):
            while mod not in MODULES and "." in mod:
                mod = mod.rsplit(".", 1)[0]
            if mod in MODULES and mod != name:
                targets.add(mod)
        edges[name] = targets
    return edges


def _prefix_match(name: str, prefixes) -> int:
    best = -1
    for p in prefixes:
        if name == p or name.startswith(p + "."):
            best = max(best, len(p))
    return best


def stage_of(name: str) -> int | None:
    """Index of the module's stage: -1 base, 0.. the STAGES, len(STAGES) the apps."""
    if name in BASE_EXACT:
        return -1
    best, stage = -1, None
    candidates = [(-1, BASE)] + [(i, p) for i, (_, p) in enumerate(STAGES)] + [(len(STAGES), APPS)]
    for i, prefixes in candidates:
        n = _prefix_match(name, prefixes)
        if n > best:
            best, stage = n, i
    return stage


def _stage_label(i: int) -> str:
    return "base" if i == -1 else "apps" if i == len(STAGES) else STAGES[i][0]


def test_every_module_has_a_stage():
    assert len(MODULES) > 50  # the walk found the package
    missing = [m for m in MODULES if stage_of(m) is None]
    assert not missing, f"add these modules to a stage in tests/test_layout.py: {missing}"


def test_no_import_cycle():
    edges = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 and frozenset(comp) not in CYCLE_ALLOWLIST:
                cycles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_imports_follow_the_flow():
    bad = []
    for name, targets in _graph().items():
        s = stage_of(name)
        for t in sorted(targets):
            st = stage_of(t)
            if s is None or st is None:  # test_every_module_has_a_stage names them
                continue
            if st == -1 or s == len(STAGES) or st <= s or (name, t) in FLOW_ALLOWLIST:
                continue
            bad.append(f"{name} ({_stage_label(s)}) imports {t} ({_stage_label(st)})")
    assert not bad, "imports against the flow:\n" + "\n".join(bad)


def test_no_private_names_across_modules():
    bad = []
    for name in MODULES:
        for mod, attr, line in _imports(name):
            if attr is None:
                private = [p for p in mod.split(".") if p.startswith("_") and p != "__init__"]
                if private:
                    bad.append(f"{name}:{line} imports private module {mod}")
                continue
            dunder = attr.startswith("__") and attr.endswith("__")
            if attr.startswith("_") and not dunder and mod != name:
                if (name, mod, attr) not in PRIVATE_IMPORT_ALLOWLIST:
                    bad.append(f"{name}:{line} imports {mod}.{attr}")
    assert not bad, "private names imported across modules:\n" + "\n".join(bad)


def test_allowlists_hold_only_live_entries():
    """An allowlisted violation that is gone must leave the list (so the list only shrinks)."""
    live = {(n, m, a) for n in MODULES for m, a, _ in _imports(n) if a}
    stale = sorted(PRIVATE_IMPORT_ALLOWLIST - live)
    assert not stale, f"remove from PRIVATE_IMPORT_ALLOWLIST: {stale}"
    edges = _graph()
    stale_flow = sorted(e for e in FLOW_ALLOWLIST if e[1] not in edges.get(e[0], ()))
    assert not stale_flow, f"remove from FLOW_ALLOWLIST: {stale_flow}"


@pytest.mark.parametrize(
    ("module", "stage"),
    [
        ("extcal_graph.sources.folder", "sources"),
        ("extcal_graph.sim.render", "sources"),
        ("extcal_graph.sim.observations", "observations"),
        ("extcal_graph.detect.edges", "detect"),
        ("extcal_graph.graph.moving", "graph"),
        ("extcal_graph.markers.parquet", "base"),
        ("extcal_graph.bench.harness", "apps"),
    ],
)
def test_stage_table(module, stage):
    assert module in MODULES
    assert _stage_label(stage_of(module)) == stage


def test_graph_builds_no_json():
    """JSON is built only in report/: no module of graph/ imports json or defines a to_json."""
    found = []
    for name, path in MODULES.items():
        if not (name == "extcal_graph.graph" or name.startswith("extcal_graph.graph.")):
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import) and any(a.name == "json" for a in node.names):
                found.append(f"{name}:{node.lineno} imports json")
            elif isinstance(node, ast.ImportFrom) and node.module == "json":
                found.append(f"{name}:{node.lineno} imports from json")
            elif isinstance(node, ast.FunctionDef) and node.name == "to_json":
                found.append(f"{name}:{node.lineno} defines to_json")
    assert len(MODULES) > 50 and any(m.startswith("extcal_graph.graph.") for m in MODULES)
    assert not found, f"build the JSON in report/ instead: {found}"
