"""The docstring examples of every module of projective_servo and sim_bridge run and give what they show.

A module whose source shows a ``>>>`` example that is not marked ``+SKIP`` must have doctest find
and run it (an example outside a docstring, e.g. in a comment, is not checked and must not look as
if it were).
"""
from __future__ import annotations

import doctest
import importlib
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ('projective_servo', 'sim_bridge')


def _modules() -> list[str]:
    names = []
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob('*.py')):
            parts = path.relative_to(REPO).with_suffix('').parts
            names.append('.'.join(parts[:-1] if parts[-1] == '__init__' else parts))
    return names


MODULES = _modules()


def test_every_module_is_listed():
    assert {'projective_servo.epipolar', 'projective_servo.calibration.pipeline', 'projective_servo.nodes.servo_node',
            'sim_bridge.world', 'sim_bridge.testing.synthetic'} <= set(MODULES)


@pytest.mark.parametrize('name', MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS, report=False)
    assert result.failed == 0, f'{result.failed} of {result.attempted} examples of {name} fail (python -m doctest -v)'
    source = Path(module.__file__).read_text()
    shown = [line for line in source.splitlines() if re.match(r'\s*>>> ', line) and '+SKIP' not in line]
    assert not shown or result.attempted > 0, f'{name} shows examples that doctest does not find: {shown[:3]}'
