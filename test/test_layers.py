"""The folders are the layers: a module imports only its own layer and the layers below it,
no import cycle exists (a function-local import counts as an import), and the node's import
loads no training, evaluation, simulator or torch module."""

import ast
import functools
import subprocess
import sys

from conftest_ros import REPO

PKG = 'grinding_force_estimator'
#: Bottom to top. A module may import its own layer and every layer before it.
LAYERS = (
    ('errors', 'settings', 'progress'),
    ('io',),
    ('estimator',),
    ('control',),
    ('training',),
    ('evaluation',),
    ('sim',),
    ('experiments', 'demo', 'bench'),
    ('nodes',),
    ('commands', 'cli', '__main__'),
)


@functools.lru_cache(maxsize=1)
def _modules():
    """``{dotted module name: path}`` of every module of the package."""
    out = {}
    for path in (REPO / PKG).rglob('*.py'):
        parts = list(path.relative_to(REPO).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts = parts[:-1]
        out['.'.join(parts)] = path
    return out


def import_graph(modules):
    """``{module: {(imported module, line, local)}}`` of the package's own imports, with
    function-local ones (``local`` True) included."""
    def resolve(name):
        while name and name not in modules:
            name = name.rpartition('.')[0]
        return name

    graph = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        package = name if path.name == '__init__.py' else name.rpartition('.')[0]
        local = {id(n) for f in ast.walk(tree)
                 if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
                 for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
        edges = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ''
                if node.level:
                    up = package.split('.')[:len(package.split('.')) - node.level + 1]
                    base = '.'.join(up + ([node.module] if node.module else []))
                targets = [f'{base}.{a.name}' for a in node.names]
            else:
                continue
            for target in targets:
                if target.split('.')[0] == PKG:
                    found = resolve(target)
                    if found and found != name:
                        edges.add((found, node.lineno, id(node) in local))
        graph[name] = edges
    return graph


@functools.lru_cache(maxsize=1)
def _graph():
    return import_graph(_modules())


def _layer(module):
    top = module.split('.')[1] if '.' in module else ''
    for i, names in enumerate(LAYERS):
        if top in names:
            return i
    return None


def cycles(graph):
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w, _, _ in graph.get(v, ()):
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_every_module_belongs_to_a_layer():
    orphans = [m for m in _modules() if m != PKG and _layer(m) is None]
    assert not orphans, f'modules outside every layer of LAYERS: {orphans}'


def test_no_import_cycle_counting_function_local_imports():
    graph = _graph()
    assert sum(len(e) for e in graph.values()) > 100       # the graph is really read
    assert not cycles(graph)


def test_cycle_detection_sees_a_function_local_import():
    fake = {'a': {('b', 1, False)}, 'b': {('a', 9, True)}}
    assert cycles(fake) == [['a', 'b']]


def test_a_layer_imports_only_itself_and_the_layers_below():
    graph = _graph()
    bad = [f'{m} -> {t} (line {line}{", function-local" if local else ""})'
           for m, edges in graph.items() if m != PKG
           for t, line, local in sorted(edges) if _layer(t) > _layer(m)]
    assert not bad, bad


def test_the_estimator_node_loads_no_training_evaluation_sim_or_torch():
    code = ('import sys, grinding_force_estimator.nodes.force_estimator\n'
            'print("\\n".join(sorted(sys.modules)))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, cwd=REPO).stdout.split()
    assert f'{PKG}.estimator.pipeline' in out            # the import really happened
    heavy = [m for m in out if m.startswith((f'{PKG}.training', f'{PKG}.evaluation',
                                             f'{PKG}.sim', f'{PKG}.experiments',
                                             f'{PKG}.demo', 'torch', 'mujoco', 'scipy',
                                             'matplotlib'))]
    assert not heavy, heavy
