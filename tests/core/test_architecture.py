"""The layering docs/ARCHITECTURE.md promises, checked on the source: no import cycle in probemde_core (type-only
imports counted), no folder importing one above it, no two modules with one name, no rclpy in it, compute modules
never import the report layer, the loop's rules live in one module, and no file cites a document that is not in
the repository."""
import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CORE = ROOT / "src" / "probemde_core" / "probemde_core"
#: the core's folders from the bottom up: a module imports only from its own folder or one below it (the
#: top-level modules are the base every folder may use)
LAYERS = ["", "sim", "data", "model", "wire", "planning", "arm", "sensing", "loop", "evaluation", "training"]
#: modules that draw or format results (matplotlib, Markdown); compute code must not need them
REPORT_LAYER = {"probemde_core.evaluation.benchmark_report", "probemde_core.evaluation.benchmark_figures", "probemde_core.evaluation.exhaustive_report",
                "probemde_core.evaluation.viz"}


def _modules() -> dict[str, tuple[Path, bool]]:
    mods = {}
    for f in CORE.rglob("*.py"):
        parts = list(f.relative_to(CORE.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        mods[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    return mods


def _runtime_imports(tree: ast.AST):
    """Every import node, those in ``if TYPE_CHECKING:`` blocks included: a type-only import is a dependency too."""
    return [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]


def _graph() -> dict[str, set[str]]:
    mods = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, (f, is_pkg) in mods.items():
        pkg = m if is_pkg else m.rpartition(".")[0]
        for node in _runtime_imports(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = pkg.split(".")[:len(pkg.split(".")) - (node.level - 1)] if node.level else []
                mod = ".".join(base + ([node.module] if node.module else [])) if node.level else (node.module or "")
                subs = [f"{mod}.{a.name}" for a in node.names]
                targets = [t for t in subs if t in mods] + ([mod] if any(t not in mods for t in subs) else [])
            for t in targets:
                r = resolve(t)
                if r and r != m and not m.startswith(r + "."):       # a package's own __init__ is not a cycle
                    graph[m].add(r)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(v: str) -> list[str] | None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return path[path.index(w):] + [w]
            if w not in state and (found := visit(w)):
                return found
        state[v] = 2
        path.pop()
        return None

    for v in sorted(graph):
        if v not in state and (found := visit(v)):
            return found
    return None


def test_core_import_graph_has_no_cycle():
    graph = _graph()
    assert len(graph) > 40 and graph["probemde_core.evaluation.benchmark"] >= {"probemde_core.loop.probing_loop"}   # the graph is real
    assert _cycle(graph) is None, f"import cycle: {' -> '.join(_cycle(graph))}"


def _layer(module: str) -> int:
    parts = module.split(".")[1:]
    return LAYERS.index(parts[0] if parts and parts[0] in LAYERS else "")


def test_every_folder_is_in_the_layer_order():
    folders = {p.name for p in CORE.iterdir() if (p / "__init__.py").exists()}
    assert folders == set(LAYERS) - {""}, f"folders not in LAYERS: {folders ^ (set(LAYERS) - {''})}"


def test_no_folder_imports_one_above_it():
    graph = _graph()
    upward = sorted(f"{m} -> {d}" for m, deps in graph.items() for d in deps if _layer(d) > _layer(m))
    assert not upward, "imports from a folder above: " + "; ".join(upward)


def test_layer_of_a_module():
    assert _layer("probemde_core.camera") == 0 and _layer("probemde_core.training.fit") == len(LAYERS) - 1
    assert _layer("probemde_core.model.unet") < _layer("probemde_core.training")


def test_no_two_modules_share_a_name():
    names: dict[str, list[str]] = {}
    for f in CORE.rglob("*.py"):
        if f.stem not in {"__init__", "__main__"}:
            names.setdefault(f.stem, []).append(f.relative_to(CORE).as_posix())
    shared = {n: p for n, p in names.items() if len(p) > 1}
    assert not shared, f"modules sharing a name: {shared}"


def test_cycle_finder_finds_cycles():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_core_never_imports_rclpy_and_compute_never_imports_reports():
    for name, (f, _) in _modules().items():
        tree = ast.parse(f.read_text())
        names = {a.name.split(".")[0] for n in _runtime_imports(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {n.module.split(".")[0] for n in _runtime_imports(tree)
                  if isinstance(n, ast.ImportFrom) and n.level == 0 and n.module}
        assert not names & {"rclpy", "rosidl_runtime_py", "probemde_nodes"}, f"{name} imports the ROS shell"
    graph = _graph()
    for name, deps in graph.items():
        if name not in REPORT_LAYER:
            assert not deps & REPORT_LAYER, f"{name} (compute) imports the report layer: {deps & REPORT_LAYER}"


@pytest.mark.parametrize("rule", [r"\.probed\[", r"fallback = True"])
def test_the_loop_rules_live_in_one_module(rule):
    """Marking probed pixels and the allowed-mask fallback are written once, in probemde_core/loop/probing_loop.py."""
    hits = [p.relative_to(ROOT).as_posix() for p in (ROOT / "src").rglob("*.py") if re.search(rule, p.read_text())]
    assert hits == ["src/probemde_core/probemde_core/loop/probing_loop.py"]


def test_no_file_cites_a_document_missing_from_the_repository():
    cited = re.compile(r"\b((?:docs/)?[A-Z][A-Z_]+\.md)\b")
    for path in [*(ROOT / "src").rglob("*.py"), *(ROOT / "bench").rglob("*.py"), *(ROOT / "tests").rglob("*.py"),
                 *ROOT.glob("*.md"), *(ROOT / "docs").glob("*.md")]:
        for doc in cited.findall(path.read_text(encoding="utf-8")):
            candidates = [ROOT / doc, ROOT / "docs" / doc]
            assert any(c.exists() for c in candidates), f"{path.relative_to(ROOT)} cites {doc}, not in the repository"
