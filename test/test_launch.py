"""The launch files, tested without ``ros2 launch``: launch and launch_ros are not installable
here (not on PyPI: the only 'launch' there is an unrelated 2017 package; on a robot PC they come
from the Jazzy apt packages). So:

* each file compiles and imports only launch, launch_ros and the standard library;
* an AST walk finds the arguments it declares (names and defaults), the executables it starts,
  their remappings and parameters, and the files it includes;
* ``generate_launch_description()`` runs against stand-ins of the few launch / launch_ros
  classes it uses (keyword arguments as in Jazzy's API), so a typo or a missing import in the
  function is caught too.

force_estimator.launch.py: the estimator only (real cells). grinding.launch.py: the closed
loop in simulation, which includes the former for its estimator.
"""

import ast
import importlib.util
import py_compile
import sys
import types

import pytest

from conftest_ros import REPO

LAUNCH = REPO / 'launch'
ESTIMATOR = LAUNCH / 'force_estimator.launch.py'
SIMULATION = LAUNCH / 'grinding.launch.py'


def _tree(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    _CONSTANTS.clear()
    _CONSTANTS.update({t.id: n.value.value for n in tree.body if isinstance(n, ast.Assign)
                       and isinstance(n.value, ast.Constant) for t in n.targets})
    return tree


def _calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', getattr(n.func, 'attr', None)) == name]


def _kw(call, name):
    return next((k.value for k in call.keywords if k.arg == name), None)


_CONSTANTS = {}      # module-level NAME = 'constant' of the file being read


def _literal(node):
    """A constant (or a module-level constant's value), ``'<LaunchConfiguration NAME>'`` for
    ``arg('NAME')`` / ``LaunchConfiguration('NAME')``, or ``'<expr>'``."""
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.Name) and node.id in _CONSTANTS:
        return _CONSTANTS[node.id]
    if isinstance(node, ast.Call) and getattr(node.func, 'id', '') in ('arg',
                                                                       'LaunchConfiguration'):
        return f'<LaunchConfiguration {node.args[0].value}>'
    return '<expr>'


def _arguments(tree):
    out = {}
    for c in _calls(tree, 'DeclareLaunchArgument'):
        default = _kw(c, 'default_value')
        out[c.args[0].value] = _literal(default) if default is not None else None
        assert _kw(c, 'description') is not None, c.args[0].value
    return out


def _nodes(tree):
    out = {}
    for c in _calls(tree, 'Node'):
        exe = _kw(c, 'executable').value
        remaps = _kw(c, 'remappings')
        out[exe] = {
            'package': _literal(_kw(c, 'package')), 'name': _literal(_kw(c, 'name')),
            'namespace': _literal(_kw(c, 'namespace')) if _kw(c, 'namespace') else None,
            'remappings': [tuple(_literal(e) for e in t.elts) for t in remaps.elts]
            if remaps is not None else [],
            'parameters': ast.unparse(_kw(c, 'parameters'))}
    return out


@pytest.mark.parametrize('path', [ESTIMATOR, SIMULATION], ids=lambda p: p.name)
def test_compiles_and_imports_only_launch(path, tmp_path):
    py_compile.compile(str(path), cfile=str(tmp_path / 'launch.pyc'), doraise=True)
    imported = set()
    for n in ast.walk(_tree(path)):
        if isinstance(n, ast.Import):
            imported |= {a.name.split('.')[0] for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            imported.add(n.module.split('.')[0])
    assert imported - set(sys.stdlib_module_names) == {'launch', 'launch_ros'}
    assert [f.name for f in _tree(path).body if isinstance(f, ast.FunctionDef)
            and f.name == 'generate_launch_description'] == ['generate_launch_description']


def test_estimator_launch_starts_the_estimator_only_with_its_arguments():
    tree = _tree(ESTIMATOR)
    assert _arguments(tree) == {
        'namespace': '', 'input_topic': 'ft_sensor/wrench',
        'output_topic': 'ft_sensor/wrench_filtered', 'params_file': '<expr>',
        'model_path': '', 'use_sim_time': ''}
    nodes = _nodes(tree)
    assert list(nodes) == ['force_estimator']       # nothing else
    node = nodes['force_estimator']
    assert node['package'] == 'grinding_force_estimator'
    assert node['namespace'] == '<LaunchConfiguration namespace>'
    assert node['remappings'] == [
        ('ft_sensor/wrench', '<LaunchConfiguration input_topic>'),
        ('ft_sensor/wrench_filtered', "<LaunchConfiguration output_topic>")]
    assert node['parameters'].startswith("[arg('params_file')]")     # the file first
    source = ast.unparse(tree)
    for name in ('model_path', 'use_sim_time'):
        assert f"arg('{name}')" in source, name
    assert not _calls(tree, 'IncludeLaunchDescription')


def test_simulation_launch_starts_the_loop_and_includes_the_estimator_launch():
    tree = _tree(SIMULATION)
    args = _arguments(tree)
    assert args == {'namespace': '', 'model_path': '', 'force_source': 'estimate',
                    'lockstep': 'false'}
    assert 'use_sim' not in args        # simulation only: the real cell has its own launch
    assert set(_nodes(tree)) == {'fake_ft_sensor', 'impedance_controller'}
    (inc,) = _calls(tree, 'IncludeLaunchDescription')
    assert "'force_estimator.launch.py'" in ast.unparse(inc)
    assert "'model_path': arg('model_path')" in ast.unparse(inc)


# ----- generate_launch_description() against stand-ins ------------------------------------
class _Recorded:
    """A launch object: records its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stand_in(name, allowed):
    """A class named ``name`` accepting at most one positional argument and the keyword
    arguments ``allowed`` (as the Jazzy API), else TypeError."""
    def init(self, *args, **kwargs):
        unknown = set(kwargs) - set(allowed)
        if unknown or len(args) > 1:
            raise TypeError(f'{name}: unexpected arguments {sorted(unknown)} {args[1:]}')
        _Recorded.__init__(self, *args, **kwargs)
    return type(name, (_Recorded,), {'__init__': init})


#: module -> {class: keyword arguments of Jazzy's constructor} (the subset these files use)
_API = {
    'launch': {'LaunchDescription': ()},
    'launch.actions': {
        'DeclareLaunchArgument': ('default_value', 'description', 'choices'),
        'OpaqueFunction': ('function', 'args', 'kwargs'),
        'GroupAction': ('scoped', 'forwarding', 'launch_configurations'),
        'IncludeLaunchDescription': ('launch_arguments',)},
    'launch.launch_description_sources': {'PythonLaunchDescriptionSource': ()},
    'launch.substitutions': {'LaunchConfiguration': ('default',),
                             'PathJoinSubstitution': (), 'ThisLaunchFileDir': ()},
    'launch_ros.actions': {
        'Node': ('executable', 'package', 'name', 'namespace', 'exec_name', 'parameters',
                 'remappings', 'ros_arguments', 'arguments', 'output', 'condition',
                 'emulate_tty'),
        'PushRosNamespace': ()},
    'launch_ros.parameter_descriptions': {'ParameterValue': ('value_type',)},
    'launch_ros.substitutions': {'FindPackageShare': ()},
}


class _Context:
    """A launch context: the launch arguments' values (defaults, then the command line)."""

    def __init__(self, **values):
        self.launch_configurations = values


def _perform(self, context):
    """``LaunchConfiguration.perform``: the argument's value in ``context``."""
    return context.launch_configurations[self.args[0]]


@pytest.fixture()
def stand_ins(monkeypatch):
    for module, classes in _API.items():
        m = types.ModuleType(module)
        for cls, allowed in classes.items():
            setattr(m, cls, _stand_in(cls, allowed))
        monkeypatch.setitem(sys.modules, module, m)
    monkeypatch.setattr(sys.modules['launch.substitutions'].LaunchConfiguration, 'perform',
                        _perform, raising=False)
    monkeypatch.setitem(sys.modules, 'launch_ros', types.ModuleType('launch_ros'))


def _generate(path):
    spec = importlib.util.spec_from_file_location(path.stem.replace('.', '_'), path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.generate_launch_description()


def _flatten(entities):
    for e in entities:
        yield e
        if type(e).__name__ == 'GroupAction':
            yield from _flatten(e.args[0])


def _estimator_node(context_values):
    """The Node the estimator launch starts with these launch arguments (the defaults plus
    ``context_values``), via its OpaqueFunction as ``ros2 launch`` runs it."""
    est = _generate(ESTIMATOR)
    entities = list(_flatten(est.args[0]))
    assert [type(e).__name__ for e in entities].count('DeclareLaunchArgument') == 6
    defaults = {e.args[0]: e.kwargs['default_value'] for e in entities
                if type(e).__name__ == 'DeclareLaunchArgument'}
    context = _Context(**dict(defaults, **context_values))
    (opaque,) = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    (node,) = opaque.kwargs['function'](context)
    assert type(node).__name__ == 'Node' and node.kwargs['executable'] == 'force_estimator'
    return node, context


def _value(x, context):
    """A parameter value as launch_ros resolves it (stand-ins: ParameterValue,
    LaunchConfiguration; anything else as it is)."""
    kind = type(x).__name__
    if kind == 'ParameterValue':
        v = _value(x.args[0], context)
        return v.lower() == 'true' if x.kwargs.get('value_type') is bool else v
    if kind == 'LaunchConfiguration':
        return _perform(x, context)
    return x


def _node_parameters(node, context):
    """The parameters the node starts with: each entry of ``parameters`` in order, a file
    (its ``'/**'`` key) or a dict, a later one overriding an earlier one (launch_ros)."""
    import yaml
    out = {}
    for entry in node.kwargs['parameters']:
        if isinstance(entry, dict):
            out.update({k: _value(v, context) for k, v in entry.items()})
        else:
            with open(_value(entry, context)) as f:
                out.update(yaml.safe_load(f)['/**']['ros__parameters'])
    return out


def test_generate_launch_description_builds(stand_ins):
    node, context = _estimator_node({'params_file': str(REPO / 'config/force_estimator.yaml')})
    params = _node_parameters(node, context)
    assert params['model_path'] == '' and 'use_sim_time' not in params
    node, context = _estimator_node({'params_file': str(REPO / 'config/force_estimator.yaml'),
                                     'model_path': '/m.npz', 'use_sim_time': 'true'})
    p = node.kwargs['parameters'][1]
    assert p['model_path'].kwargs == {'value_type': str}
    assert p['use_sim_time'].kwargs == {'value_type': bool}

    sim = _generate(SIMULATION)
    entities = list(_flatten(sim.args[0]))
    names = [type(e).__name__ for e in entities]
    assert names.count('Node') == 2 and names.count('IncludeLaunchDescription') == 1
    assert names.count('PushRosNamespace') == 1


@pytest.mark.parametrize('given,expect', [
    ({}, {'model_path': '/user/model.npz', 'use_sim_time': True}),
    ({'model_path': '/cli/model.npz', 'use_sim_time': 'false'},
     {'model_path': '/cli/model.npz', 'use_sim_time': False}),
])
def test_the_users_params_file_is_not_overridden_by_empty_arguments(stand_ins, tmp_path,
                                                                    given, expect):
    """A model_path (and use_sim_time) in the user's parameter file holds unless the launch
    argument is given: an empty default passed after the file used to replace it, so the
    shipped model ran instead of the user's."""
    user = tmp_path / 'mine.yaml'
    user.write_text("'/**':\n  ros__parameters:\n    model_path: /user/model.npz\n"
                    '    use_sim_time: true\n    saturation_n: 300.0\n')
    node, context = _estimator_node(dict(params_file=str(user), **given))
    params = _node_parameters(node, context)
    assert {k: params[k] for k in expect} == expect
    assert params['saturation_n'] == 300.0
