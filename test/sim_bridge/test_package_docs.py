"""The sim_bridge package docstring lists every module of the package."""
from __future__ import annotations

from pathlib import Path

import sim_bridge


def test_package_docstring_lists_every_module():
    doc = sim_bridge.__doc__
    root = Path(sim_bridge.__file__).parent
    modules = sorted([p.stem for p in root.glob('*.py') if p.stem != '__init__']
                     + [p.parent.name for p in root.glob('*/__init__.py')])  # subpackages too
    assert {'study', 'baselines', 'world', 'sim_node'} <= set(modules)
    missing = [m for m in modules if f'``{m}``' not in doc]
    assert not missing, f'sim_bridge/__init__.py does not describe {missing}'
