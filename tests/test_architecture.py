"""The house's architecture, checked on the code itself (AST, nothing is imported):

* the wings of run/ import one way: a module imports its own wing or the wings below it,
  never one above (WINGS, bottom to top); forms/ and gauges/ import nothing of run/;
* no module outside the scene wing indexes the raw scene tables (``scene["flow"]["gauge"]``):
  they read the typed run.scene.Scene;
* no ``kind ==`` / ``kind.order ==`` branch on field kinds outside forms/fields/: what differs
  between field kinds is the kind object's.

Each checker is also run on a small synthetic tree with one violation, so that a checker that
cannot fail would fail here.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import ROOT

#: bottom to top; a module may import its own level and the levels below it
WINGS = ["gauges", "forms", "run.process", "run.outdir", "run.surfaces", "run.solvers",
         "run.scene", "run.problem", "run.output", "run.driver"]
#: the front door of run/: entry points, the public API and the benchmarks may import any wing
TOP = "run"
SCENE_SECTIONS = {"surface", "field", "energy", "flow", "constraints", "time",
                  "discretization", "solver", "output", "limits", "terms", "petsc"}


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_module(root: Path, dotted: str) -> bool:
    p = root / Path(*dotted.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def imports(root: Path, path: Path):
    """(line, absolute module) of every import in a file, lazy ones inside functions too;
    ``from run import scene`` imports the module run.scene, ``from run.scene import load``
    the module run.scene."""
    name = module_name(root, path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = {f"{mod}.{a.name}" if _is_module(root, f"{mod}.{a.name}") else mod
                       for a in node.names}
            for t in sorted(targets):
                yield node.lineno, t


def level(module: str) -> int | None:
    """The wing level of a module of ours (len(WINGS) for the top of run/), None otherwise."""
    for i in reversed(range(len(WINGS))):
        w = WINGS[i]
        if module == w or module.startswith(w + "."):
            return i
    if module == TOP or module.startswith(TOP + "."):
        return len(WINGS)
    return None


def upward_imports(root: Path, packages=("run", "forms", "gauges")) -> list[str]:
    out = []
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            me = level(module_name(root, path))
            for line, mod in imports(root, path):
                them = level(mod)
                if them is not None and me is not None and them > me:
                    out.append(f"{path.relative_to(root)}:{line} imports {mod} "
                               f"({_wing(them)} is above {_wing(me)})")
    return out


def _wing(i: int) -> str:
    return WINGS[i] if i < len(WINGS) else f"the top of {TOP}/"


def raw_scene_indexing(root: Path) -> list[str]:
    """``x["section"]["key"]`` with a scene section name, and ``scene["section"]`` /
    ``scene.get("section")`` on a name that holds a scene (scene, sc, s.scene...), outside the
    scene wing."""
    out = []
    for path in sorted((root / "run").rglob("*.py")):
        name = module_name(root, path)
        if name == "run.scene" or name.startswith("run.scene."):
            continue
        counted = set()    # the inner subscript of a hit x["flow"]["gauge"]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            hit = None
            if isinstance(node, ast.Subscript) and _str(node.slice) is not None and \
                    id(node) not in counted:
                inner = node.value
                if isinstance(inner, ast.Subscript) and _str(inner.slice) in SCENE_SECTIONS:
                    hit = f'[{_str(inner.slice)!r}][{_str(node.slice)!r}]'
                    counted.add(id(inner))
                elif _str(node.slice) in SCENE_SECTIONS and _is_scene(inner):
                    hit = f'scene[{_str(node.slice)!r}]'
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                    node.func.attr == "get" and _is_scene(node.func.value) and node.args and \
                    _str(node.args[0]) in SCENE_SECTIONS:
                hit = f'scene.get({_str(node.args[0])!r})'
            if hit:
                out.append(f"{path.relative_to(root)}:{node.lineno} indexes a raw scene: {hit}")
    return out


def _str(node):
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) \
        else None


def _is_scene(node) -> bool:
    names = {"scene", "sc", "scene_dict"}
    if isinstance(node, ast.Name):
        return node.id in names
    return isinstance(node, ast.Attribute) and node.attr in names


#: the names of the field kinds (forms.fields.KINDS), as a comparison would spell them
FIELD_KIND_NAMES = {"scalar", "vector", "tensor", "qtensor"}


def kind_branches(root: Path) -> list[str]:
    """Comparisons with a field kind's name (``kind == "qtensor"``, ``k.name in ("tensor",
    "qtensor")``) or of a kind's tensor order (``kind.order == 2``) outside forms/fields/."""
    out = []
    for pkg in ("run", "forms", "gauges"):
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root)
            if rel.parts[:2] == ("forms", "fields") or rel == Path("forms/fields.py"):
                continue
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Compare) and (
                        any(_is_order(x) for x in [node.left] + node.comparators)
                        or any(_names_a_kind(c) for c in [node.left] + node.comparators)):
                    out.append(f"{rel}:{node.lineno} branches on a field kind")
    return out


def _names_a_kind(node) -> bool:
    if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
        return any(_names_a_kind(e) for e in node.elts)
    return _str(node) in FIELD_KIND_NAMES


def _is_order(node) -> bool:
    """kind.order, self.kind.order, field_kind.order, p.kind.order"""
    if not (isinstance(node, ast.Attribute) and node.attr == "order"):
        return False
    v = node.value
    return (isinstance(v, ast.Name) and v.id in ("kind", "field_kind", "k")) or \
        (isinstance(v, ast.Attribute) and v.attr in ("kind", "field_kind"))


# -- the checks on the code ---------------------------------------------------------------------
def test_no_wing_imports_a_wing_above_it():
    bad = upward_imports(ROOT)
    assert not bad, "\n".join(bad)


def test_no_module_outside_the_scene_wing_indexes_raw_scene_tables():
    bad = raw_scene_indexing(ROOT)
    assert not bad, "\n".join(bad)


def test_no_branch_on_field_kinds_outside_their_registry():
    bad = kind_branches(ROOT)
    assert not bad, "\n".join(bad)


def test_every_wing_says_what_belongs_there():
    for w in WINGS[2:]:
        init = ROOT / Path(*w.split(".")) / "__init__.py"
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and len(doc) > 80, f"{init} has no docstring that says what belongs there"


# -- the checkers can fail ----------------------------------------------------------------------
def _tree(tmp_path, files: dict) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for d in ("run", "forms", "gauges"):
        (tmp_path / d).mkdir(exist_ok=True)
    return tmp_path


@pytest.mark.parametrize("importer, line", [
    ("run/scene/checks.py", "from run.problem.compose import build_problem\n"),
    ("run/scene/checks.py", "def f():\n    from ..driver import run\n"),
    ("run/process/cli.py", "from run import scene\n"),
    ("forms/flow.py", "import run.process.errors\n"),
])
def test_the_import_checker_sees_an_upward_import(tmp_path, importer, line):
    root = _tree(tmp_path, {importer: line})
    assert len(upward_imports(root)) == 1


def test_the_import_checker_allows_downward_and_sideways(tmp_path):
    root = _tree(tmp_path, {"run/driver/run.py": "from run.problem import build_problem\n"
                                                 "from run.driver import checks\n",
                            "run/api.py": "from run.driver.run import Run\n",
                            "run/scene/checks.py": "from forms.fields import KINDS\n"})
    assert upward_imports(root) == []


@pytest.mark.parametrize("code", [
    'x = scene["flow"]["gauge"]\n',
    'def f(run):\n    return run.scene["time"]\n',
    'def f(sc):\n    return sc.get("terms", {})\n',
    'def f(s):\n    tm = s["time"]["dt"]\n',
])
def test_the_scene_checker_sees_raw_indexing(tmp_path, code):
    root = _tree(tmp_path, {"run/output/writers.py": code})
    assert len(raw_scene_indexing(root)) == 1


def test_the_scene_checker_allows_rows_and_the_scene_wing(tmp_path):
    root = _tree(tmp_path, {"run/output/writers.py": 'e = row["energy"]\nE = e["energy"][-1]\n',
                            "run/scene/checks.py": 'x = s["flow"]["gauge"]\n'})
    assert raw_scene_indexing(root) == []


@pytest.mark.parametrize("code", ['if kind.order == 2:\n    pass\n',
                                  'ok = p.kind.name in ("tensor", "qtensor")\n',
                                  'if kind_name == "qtensor":\n    pass\n'])
def test_the_kind_checker_sees_a_branch(tmp_path, code):
    root = _tree(tmp_path, {"run/output/writers.py": code})
    assert len(kind_branches(root)) == 1
