"""The layout of ``experiments/`` and ``ipblr_jax/``, read from the sources with
``ast``: no import circle, generic modules that import no study, and the layers of
``experiments/`` (command, figures, tools, studies) each importing only those below."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("experiments", "ipblr_jax")
STUDIES = ("experiments.paper", "experiments.deepsea")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


SOURCES = {
    module_name(path): path
    for package in PACKAGES
    for path in sorted((ROOT / package).rglob("*.py"))
}


def imported(name: str, path: Path) -> set[str]:
    """The project modules that ``name`` imports, anywhere in its file (a function's
    imports too); ``from package import module`` counts as the module."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0]
                base = f"{anchor}.{base}" if base else anchor
            targets = [f"{base}.{alias.name}" for alias in node.names]
            targets = [t if t in SOURCES else base for t in targets]
        else:
            continue
        found |= {t for t in targets if t in SOURCES and t != name}
    return found


GRAPH = {name: imported(name, path) for name, path in SOURCES.items()}


def is_study(name: str) -> bool:
    return any(name == study or name.startswith(study + ".") for study in STUDIES)


# the command, the figure layer, the tools and the two entry points
GENERIC = tuple(
    name for name in SOURCES if name.startswith("experiments.") and not is_study(name)
)


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` as a list of its modules, or None (depth-first search)."""
    state: dict[str, str] = {}

    def visit(node: str, trail: list[str]) -> list[str] | None:
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                return trail[trail.index(nxt) :] + [nxt]
            if nxt not in state:
                cycle = visit(nxt, [*trail, nxt])
                if cycle:
                    return cycle
        state[node] = "done"
        return None

    for start in sorted(graph):
        if start not in state:
            cycle = visit(start, [start])
            if cycle:
                return cycle
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_the_graph_holds_the_known_edges():
    assert "experiments.command.run" in GRAPH["experiments.run"]
    assert "experiments.command.folder" in GRAPH["experiments.command.run"]
    assert "experiments.paper.settings" in GRAPH["experiments.paper"]
    assert "ipblr_jax._spectrum" in GRAPH["ipblr_jax.blr"]


def test_no_import_circle():
    assert find_cycle(GRAPH) is None


@pytest.mark.parametrize("name", GENERIC)
def test_generic_modules_import_no_study(name):
    studies = {module for module in GRAPH[name] if is_study(module)}
    assert not studies, f"{name} imports {sorted(studies)}"


@pytest.mark.parametrize("study", ["experiments.paper", "experiments.deepsea"])
def test_a_study_imports_no_other_study(study):
    """A study reads its own folders: where it cites another study's result, its
    report links to that study's report."""
    mine = [name for name in GRAPH if name == study or name.startswith(study + ".")]
    assert mine
    for name in mine:
        others = [n for n in GRAPH[name] if is_study(n) and not n.startswith(study)]
        assert not others, f"{name} imports {others}"


# experiments/, bottom to top: the package's own __init__ (default_host_devices), the
# command, the figure layer, the tools; the studies and the two entry points on top.
LAYERS = ("experiments.command", "experiments.figures", "experiments.tools")
ENTRY_POINTS = ("experiments.run", "experiments.report")


def layer(name: str) -> int:
    if name == "experiments":
        return 0
    for rank, package in enumerate(LAYERS, start=1):
        if name == package or name.startswith(package + "."):
            return rank
    assert is_study(name) or name in ENTRY_POINTS, f"{name} is in no layer"
    return len(LAYERS) + 1


EXPERIMENTS = sorted(n for n in SOURCES if n.split(".")[0] == "experiments")


def test_every_experiments_module_is_in_a_layer():
    flat = [n for n in EXPERIMENTS if n.count(".") == 1 and not is_study(n)]
    assert sorted(flat) == sorted({*LAYERS, *ENTRY_POINTS}), flat
    assert layer("experiments.command.plan") < layer("experiments.figures.suite")
    assert layer("experiments.figures.suite") < layer("experiments.tools.bench")
    assert layer("experiments.tools.bench") < layer("experiments.paper.settings")


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_a_layer_imports_no_higher_layer(name):
    higher = sorted(
        module
        for module in GRAPH[name]
        if module.split(".")[0] == "experiments" and layer(module) > layer(name)
    )
    assert not higher, f"{name} imports {higher}"


def test_the_library_core_imports_neither_flax_nor_gymnax():
    tree = ast.parse(SOURCES["ipblr_jax.blr"].read_text())
    names = {
        alias.name.split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.Import)
        for alias in node.names
    } | {
        (node.module or "").split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom)
    }
    assert not {"flax", "gymnax"} & names


def is_library(name: str) -> bool:
    """``ipblr_jax`` outside its harness: the part a user imports into an agent."""
    in_package = name == "ipblr_jax" or name.startswith("ipblr_jax.")
    return in_package and not name.startswith("ipblr_jax.harness")


LIBRARY = sorted(name for name in SOURCES if is_library(name))


def test_the_walk_finds_the_harness_and_its_edges():
    assert "ipblr_jax.harness.runner" in SOURCES and "ipblr_jax.train" in LIBRARY
    assert "ipblr_jax.train" in GRAPH["ipblr_jax.harness.program"]  # harness -> lib
    assert "ipblr_jax.agents.blr_head" in GRAPH["ipblr_jax.agents"]


@pytest.mark.parametrize("name", LIBRARY)
def test_the_library_imports_neither_the_harness_nor_the_experiments(name):
    bad = {
        module
        for module in GRAPH[name]
        if not is_library(module) and module.startswith(("ipblr_jax", "experiments"))
    }
    assert not bad, f"{name} imports {sorted(bad)}"


def test_importing_the_library_loads_no_harness(tmp_path):
    """In a fresh interpreter: the BLR functions load neither flax nor gymnax, and
    the training program (``make_train``) loads no harness module and no study."""
    import subprocess
    import sys

    script = (
        "import sys\n"
        "from ipblr_jax import beta_fixed_point, td_targets, thompson_sample\n"
        "assert not {'flax', 'gymnax'} & set(sys.modules), 'BLR functions'\n"
        "from ipblr_jax import make_train\n"
        "import ipblr_jax.train\n"
        "bad = [m for m in sys.modules\n"
        "       if m.startswith(('ipblr_jax.harness', 'experiments'))]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", script], check=True, cwd=ROOT, timeout=120)
