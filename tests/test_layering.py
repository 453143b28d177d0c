"""The core's layers (docs/ARCHITECTURE.md) are enforced here: a subpackage may import only the
layers listed for it. The check reads every import statement, module level and lazy ones
inside functions, so an import hidden in a function body cannot cross a boundary either."""
import ast
from pathlib import Path

import pytest

import dcgrasp_ros.core

CORE = Path(dcgrasp_ros.core.__file__).parent

ALLOWED = {
    'common': set(),
    'geometry': {'common'},
    'hand': {'common', 'geometry'},
    'diffusion': {'common'},
    'refinement': {'common', 'geometry', 'hand'},
    'metrics': {'common', 'geometry', 'hand'},
    'pipeline': {'common', 'geometry', 'hand', 'diffusion', 'refinement', 'metrics', 'robot'},
    'data': {'common', 'geometry', 'hand', 'refinement', 'metrics'},
    'training': {'common', 'geometry', 'hand', 'diffusion', 'data', 'pipeline'},
    'evaluation': {'common', 'geometry', 'hand', 'diffusion', 'refinement', 'metrics', 'pipeline',
                   'data', 'robot'},
    'robot': {'common', 'geometry', 'hand'},
}
"""Layer -> the layers it may import (besides itself)."""
ROS_SIDE = ('dcgrasp_ros.node', 'dcgrasp_ros.params', 'dcgrasp_ros.conversions',
            'dcgrasp_ros.client', 'dcgrasp_ros.cli', 'dcgrasp_ros.commands')


def imported_modules(path: Path, core: Path = CORE):
    """Absolute names of every dcgrasp_ros module ``path`` imports (relative ones resolved)."""
    rel = path.relative_to(core.parents[1]).with_suffix('')
    package = list(rel.parts[:-1])
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            mod = '.'.join(base + ([node.module] if node.module else []))
            out += [mod] if node.module else [f'{mod}.{a.name}' for a in node.names]
            if mod in ('dcgrasp_ros.core', 'dcgrasp_ros'):
                out += [f'{mod}.{a.name}' for a in node.names]
    return [m for m in out if m.split('.')[0] == 'dcgrasp_ros']


def violations(core: Path = CORE):
    bad = []
    for path in sorted(core.rglob('*.py')):
        parts = path.relative_to(core).parts
        if len(parts) < 2:
            continue                                   # core/__init__.py
        layer = parts[0]
        for mod in imported_modules(path, core):
            if mod.startswith(ROS_SIDE):
                bad.append(f'{path.relative_to(core)} imports the ROS side: {mod}')
                continue
            names = mod.split('.')
            if names[:2] != ['dcgrasp_ros', 'core'] or len(names) < 3:
                continue
            target = names[2]
            if target != layer and target not in ALLOWED.get(layer, set()):
                bad.append(f'{path.relative_to(core)} ({layer}) imports {mod} ({target})')
    return bad


def test_every_core_folder_is_a_known_layer():
    folders = {p.name for p in CORE.iterdir() if p.is_dir() and (p / '__init__.py').exists()}
    assert folders == set(ALLOWED), folders ^ set(ALLOWED)
    loose = sorted(p.name for p in CORE.glob('*.py') if p.name != '__init__.py')
    assert not loose, f'modules outside a layer folder: {loose}'


def test_no_layer_boundary_is_crossed():
    assert violations() == []


@pytest.mark.parametrize('layer, line, crossing', [
    ('diffusion', 'from dcgrasp_ros.core.hand.model import load_hand_model', 'hand'),
    ('pipeline', '    from dcgrasp_ros.core.evaluation import benchmark', 'evaluation'),
    ('geometry', 'from ..refinement.refine import refine', 'refinement'),
    ('common', 'import dcgrasp_ros.node', 'ROS side'),
])
def test_the_check_fails_on_a_crossed_boundary(tmp_path, layer, line, crossing):
    """A copy of the core with one forbidden import added is refused, naming the crossing."""
    fake = tmp_path / 'dcgrasp_ros' / 'core'
    (fake / layer).mkdir(parents=True)
    (fake / layer / 'bad.py').write_text(f'def f():\n    pass\n\n\n{line.strip()}\n')
    found = violations(fake)
    assert len(found) == 1 and layer in found[0], found
    assert crossing.split()[0].lower() in found[0].lower()
