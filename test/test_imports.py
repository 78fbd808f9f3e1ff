"""Tests and benchmarks import the packages as installed code: no ``sys.path`` edits, nothing
imported from ``test/``, one ``conftest.py`` (at the root), so every helper has one importable home
(``projective_servo.testing``, ``sim_bridge.testing``, ``projective_servo.launching``)."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TREES = ('test', 'benchmarks', 'projective_servo', 'sim_bridge')


def _sources() -> list[Path]:
    return sorted(p for tree in TREES for p in (REPO / tree).rglob('*.py'))


def _path_edits(tree: ast.AST) -> list[int]:
    """Lines that change sys.path (sys.path.insert/append/extend, or assign to sys.path)."""
    lines = []
    for node in ast.walk(tree):
        target = None
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            target = node.func.value
        elif isinstance(node, (ast.Assign, ast.AugAssign)):
            target = node.targets[0] if isinstance(node, ast.Assign) else node.target
        if (isinstance(target, ast.Attribute) and target.attr == 'path' and isinstance(target.value, ast.Name)
                and target.value.id == 'sys'):
            lines.append(node.lineno)
    return sorted(lines)


def _test_modules() -> set[str]:
    """Names a file could import from test/ if a folder of it were on sys.path (its modules)."""
    return {p.stem for p in (REPO / 'test').rglob('*.py')} - {'conftest'} | {'test'}


def test_no_sys_path_edits():
    found = [f'{p.relative_to(REPO)}:{line}' for p in _sources() for line in _path_edits(ast.parse(p.read_text()))]
    assert not found, f'sys.path edited at {found}'


def test_nothing_is_imported_from_the_test_folder():
    local = _test_modules()
    found = []
    for path in _sources():
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module
                     else [])
            found += [f'{path.relative_to(REPO)}: {n}' for n in names if n.split('.')[0] in local]
    assert not found, f'imports from test/: {found}'


def test_one_conftest_at_the_root():
    assert (REPO / 'conftest.py').is_file()
    assert sorted(p.relative_to(REPO).as_posix() for p in REPO.rglob('conftest.py')
                  if not {'.venv', 'build', 'install'} & set(p.relative_to(REPO).parts)) == ['conftest.py']


def test_the_checks_see_what_they_look_for():
    assert _path_edits(ast.parse('import sys\nsys.path.insert(0, "x")\nsys.path = []\n')) == [2, 3]
    assert _path_edits(ast.parse('import os\nos.path.join("a")\n')) == []
    assert 'synthetic' not in _test_modules() and 'test_lint' in _test_modules()
