"""The package's layout (`impactsim/__init__.py` names the families): arrows point one way,
from each family to those below it; no import circle; no private name imported across
families; no module far past 500 lines; the public API the README uses is importable."""

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "impactsim"
# bottom to top: a family may import from those before it in this list, and from itself
FAMILIES = ("_core", "_compile", "_solver", "_model", "_experiment", "_inference", "_sweep", "")
MAX_LINES = 500


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        yield ".".join(parts[:-1] if parts[-1] == "__init__" else parts), path


def _family(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 and parts[1].startswith("_") else ""


def _imports(module: str, path: Path):
    """(imported module, names, at top level) for each relative import of `module`."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    tree = ast.parse(path.read_text())
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".")[: len(package.split(".")) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:
                full = f"{target}.{alias.name}"
                is_module = (PACKAGE.parent / (full.replace(".", "/") + ".py")).exists() or (
                    PACKAGE.parent / full.replace(".", "/")
                ).is_dir()
                yield (full if is_module else target), alias.name, id(node) in top


MODULES = dict(_modules())
EDGES = [(m, t, name, top) for m, p in MODULES.items() for t, name, top in _imports(m, p)]


def test_every_import_points_down_the_families():
    wrong = []
    for module, target, _, _ in EDGES:
        if target == "impactsim":
            continue
        src, dst = FAMILIES.index(_family(module)), FAMILIES.index(_family(target))
        if dst > src:
            wrong.append(f"{module} -> {target}")
    assert not wrong, wrong


def test_no_import_circle():
    graph = {}
    for module, target, _, _ in EDGES:
        if target != module and target in MODULES and not module.endswith("impactsim"):
            graph.setdefault(module, set()).add(target)
    seen, stack, circles = set(), [], []

    def visit(node):
        if node in stack:
            circles.append(stack[stack.index(node) :] + [node])
            return
        if node in seen:
            return
        seen.add(node)
        stack.append(node)
        for nxt in graph.get(node, ()):
            visit(nxt)
        stack.pop()

    for node in graph:
        visit(node)
    assert not circles, circles


def test_no_private_name_imported_across_families():
    crossing = [
        f"{module} imports {target}.{name}"
        for module, target, name, _ in EDGES
        if name.startswith("_")
        and _family(module) != _family(target)
        and not (module == "impactsim" and name == "_cache")
    ]
    assert not crossing, crossing


@pytest.mark.parametrize("module", sorted(MODULES))
def test_module_size(module):
    lines = MODULES[module].read_text().count("\n")
    assert lines <= MAX_LINES, f"{module}: {lines} lines, split it by concept"


def test_the_names_the_readme_uses_are_importable():
    import impactsim as im

    readme = (PACKAGE.parent / "README.md").read_text()
    names = set(re.findall(r"\bim\.([A-Za-z_]\w*)", readme))
    names |= set(re.findall(r"\bimpactsim\.([A-Za-z_]\w*)", readme)) - {"cli"}
    assert names, "the README uses the API"
    missing = sorted(n for n in names if not hasattr(im, n) and n not in ("plots",))
    assert not missing, missing
    assert im.__version__
    for name in im.__all__:
        assert hasattr(im, name), name
    from impactsim.plots import plot_sweep  # noqa: F401  (the README names it)


def _longest_chain() -> list[str]:
    """The longest chain of imports between the package's modules (none is circular)."""
    graph = {}
    for module, target, _, _ in EDGES:
        if target != module and target in MODULES and module != "impactsim":
            graph.setdefault(module, set()).add(target)
    memo = {}

    def chain(node):
        if node not in memo:
            memo[node] = [node] + max((chain(n) for n in graph.get(node, ())), key=len, default=[])
        return memo[node]

    return max((chain(m) for m in graph), key=len)


if __name__ == "__main__":  # python tests/test_layout.py: the figures of the layout
    sizes = sorted(((p.read_text().count("\n"), m) for m, p in MODULES.items()), reverse=True)
    print(f"{len(MODULES)} modules; the largest: " + ", ".join(f"{m} {n}" for n, m in sizes[:5]))
    longest = _longest_chain()
    print(f"longest import chain, {len(longest)} modules: " + " -> ".join(longest))
