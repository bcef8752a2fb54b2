"""Settings declared once: fields check and coerce values, the shipped YAML is generated from
them, the CLI options and the node's parameters are derived from the same fields."""

import argparse
import dataclasses
import math

import pytest
import yaml

from grinding_force_estimator import settings as S
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.nodes import settings as NS
from grinding_force_estimator.nodes.settings import EstimatorNodeSettings, estimator_yaml
from grinding_force_estimator.estimator.pipeline import PipelineConfig

from conftest_ros import REPO


@dataclasses.dataclass(frozen=True)
class Demo:
    gain: float = S.setting(1.5, 'A gain [-]', low=0.0, high=10.0)
    count: int = S.setting(3, 'A count', low=1)
    mode: str = S.setting('a', 'A mode', choices=('a', 'b'), read_only=True)
    flag: bool = S.setting(False, 'A flag', node=False)
    limit: float = S.setting(math.inf, 'A limit [N]', allow_inf=True)
    gains: tuple = S.setting([1, 2, 3], 'Gains per axis [N/m]', low=0.0, length=3)

    def __post_init__(self):
        S.validate(self)


@pytest.mark.parametrize('kwargs, match', [
    ({'gain': 'x'}, r"Demo.gain='x': must be a number"),
    ({'gain': 11}, r'Demo.gain=11.0: must be <= 10.0'),
    ({'count': 0}, r'Demo.count=0: must be >= 1'),
    ({'count': 1.5}, r'Demo.count=1.5: must be an integer'),
    ({'mode': 'c'}, r"Demo.mode='c': expected one of \('a', 'b'\)"),
    ({'flag': 1}, r'Demo.flag=1: must be true or false'),
    ({'gain': math.nan}, r'Demo.gain=nan: must be a finite number'),
    ({'gain': 10.0 * (1 + 1e-5)}, r'Demo.gain=10.0001: must be <= 10.0'),
    ({'gains': (1.0, 2.0)}, r'Demo.gains=\(1.0, 2.0\): must have 3 values'),
    ({'gains': (1.0, -2.0, 3.0)}, r'Demo.gains\[1\]=-2.0: must be >= 0.0'),
    ({'gains': (1.0, math.inf, 3.0)}, r'Demo.gains\[1\]=inf: must be a finite number'),
    ({'gains': 'abc'}, r"Demo.gains='abc': must be a list of numbers"),
    ({'gains': (1.0, True, 3.0)}, r'Demo.gains\[1\]=True: must be a number'),
])
def test_bad_values_are_refused_naming_the_value(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Demo(**kwargs)


def test_values_are_coerced_and_round_trip():
    d = Demo(gain=2, count=4.0, gains=[4, 5, 6.5])
    assert d.gain == 2.0 and isinstance(d.gain, float) and d.count == 4
    assert d.gains == (4.0, 5.0, 6.5) and all(isinstance(v, float) for v in d.gains)
    assert Demo().gains == (1.0, 2.0, 3.0)
    assert S.to_dict(d) == {'gain': 2.0, 'count': 4, 'mode': 'a', 'flag': False,
                            'limit': None, 'gains': [4.0, 5.0, 6.5]}
    assert S.from_mapping(Demo, {'gain': 3.0}).gain == 3.0
    with pytest.raises(ConfigError, match=r"unknown settings \['bogus'\]"):
        S.from_mapping(Demo, {'bogus': 1})


def test_float_ranges_admit_rclpys_tolerance_at_their_edges():
    """rclpy accepts a double within 1e-6 (relative) of a range's edge; the settings do too,
    so a value rclpy took is never refused afterwards. Integers have exact ranges."""
    assert Demo(gain=10.0 * (1 + 1e-7)).gain > 10.0
    with pytest.raises(ConfigError, match=r'gains\[0\]=-1e-09: must be >= 0.0'):
        Demo(gains=(-1e-9, 0.0, 1.0))      # relative: no tolerance at a zero edge
    with pytest.raises(ConfigError, match='must be >= 1'):
        Demo(count=0)


def test_cli_options_come_from_the_fields():
    parser = argparse.ArgumentParser()
    S.add_options(parser, Demo)
    args = parser.parse_args(['--gain', '4', '--mode', 'b', '--flag', '--gains', '1', '2',
                              '3'])
    d = S.options_of(args, Demo)
    assert (d.gain, d.mode, d.flag, d.count, d.gains) == (4.0, 'b', True, 3, (1.0, 2.0, 3.0))
    assert 'A gain [-] (default 1.5)' in parser.format_help()
    with pytest.raises(SystemExit):
        parser.parse_args(['--mode', 'z'])


def test_yaml_lists_every_node_setting_with_its_description():
    text = S.yaml_text((Demo(),))
    data = yaml.safe_load(text)['/**']['ros__parameters']
    assert data == {'gain': 1.5, 'count': 3, 'mode': 'a', 'limit': math.inf,
                    'gains': [1.0, 2.0, 3.0]}
    assert '# A mode (one of a, b; read-only)' in text
    assert '# Gains per axis [N/m] (3 values; >= 0.0; changeable at run time)' in text
    assert '# A gain [-] (range [0.0, 10.0]; changeable at run time)' in text


def test_the_shipped_estimator_yaml_is_the_generated_one():
    path = REPO / 'config' / 'force_estimator.yaml'
    assert path.read_text() == estimator_yaml(), \
        'regenerate: python -m grinding_force_estimator.nodes.settings --write config'
    params = yaml.safe_load(path.read_text())['/**']['ros__parameters']
    names = [n for cls in (EstimatorNodeSettings, PipelineConfig)
             for n, _, spec in S.specs(cls) if spec.node]
    assert list(params) == names
    PipelineConfig(**{k: v for k, v in params.items() if k in
                      {n for n, _, _ in S.specs(PipelineConfig)}})
    EstimatorNodeSettings(**{k: v for k, v in params.items()
                             if k in {n for n, _, _ in S.specs(EstimatorNodeSettings)}})


@pytest.mark.parametrize('node', NS.NODES)
def test_each_shipped_parameter_file_is_the_generated_one(node):
    """config/<node>.yaml is the text generated from the node's settings dataclasses, keyed
    '/**' (any node name, any namespace), every node setting once, each value accepted by its
    dataclass."""
    path = REPO / 'config' / f'{node}.yaml'
    assert path.read_text() == NS.node_yaml(node), \
        'regenerate: python -m grinding_force_estimator.nodes.settings --write config'
    data = yaml.safe_load(path.read_text())
    assert list(data) == ['/**']
    params = data['/**']['ros__parameters']
    groups = NS.node_groups(node)
    assert list(params) == [n for g in groups for n, _, spec in S.specs(g) if spec.node]
    for g in groups:
        names = {n for n, _, _ in S.specs(g)}
        assert type(g)(**{k: v for k, v in params.items() if k in names}) == g
    assert max(len(line) for line in path.read_text().splitlines()) <= 99


def test_the_generator_writes_every_file(tmp_path, capsys):
    assert NS.main(['--write', str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f'{n}.yaml' for n in NS.NODES)
    assert (tmp_path / 'fake_ft_sensor.yaml').read_text() == NS.node_yaml('fake_ft_sensor')
    assert NS.main(['impedance_controller']) == 0
    assert capsys.readouterr().out == NS.node_yaml('impedance_controller')


@pytest.mark.parametrize('node', NS.NODES)
def test_docs_parameter_tables_are_the_generated_ones(node):
    """docs/ros.md's parameter table of each node is generated from the same fields."""
    text = (REPO / 'docs' / 'ros.md').read_text()
    start = f'<!-- parameters {node}: generated, python -m grinding_force_estimator.nodes' \
        f'.settings {node} --table -->\n'
    assert start in text, f'docs/ros.md lacks the table of {node}'
    body = text[text.index(start) + len(start):]
    assert body[:body.index('<!-- end parameters -->')] == NS.node_table(node)
    assert NS.main([node, '--table']) == 0


def test_markdown_table_lists_ranges_choices_and_arrays():
    table = S.markdown_table((Demo(),))
    lines = table.splitlines()
    assert lines[0] == '| parameter | default | range | run time | meaning |'
    assert '| `gain` | `1.5` | 0.0 .. 10.0 | yes | A gain [-] |' in lines
    assert '| `mode` | `\'a\'` | `a`, `b` | read-only | A mode |' in lines
    assert '| `gains` | `[1.0, 2.0, 3.0]` | 3 values, each 0.0 .. | yes | Gains per axis ' \
        '[N/m] |' in lines
    assert not any('`flag`' in ln for ln in lines)      # not a node setting
