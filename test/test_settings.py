"""Settings declared once: fields check and coerce values, the shipped YAML is generated from
them, the CLI options and the node's parameters are derived from the same fields."""

import argparse
import dataclasses
import math

import pytest
import yaml

from grinding_force_estimator import settings as S
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.nodes.settings import EstimatorNodeSettings, estimator_yaml
from grinding_force_estimator.pipeline import PipelineConfig

from conftest_ros import REPO


@dataclasses.dataclass(frozen=True)
class Demo:
    gain: float = S.setting(1.5, 'A gain [-]', low=0.0, high=10.0)
    count: int = S.setting(3, 'A count', low=1)
    mode: str = S.setting('a', 'A mode', choices=('a', 'b'), read_only=True)
    flag: bool = S.setting(False, 'A flag', node=False)
    limit: float = S.setting(math.inf, 'A limit [N]', allow_inf=True)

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
])
def test_bad_values_are_refused_naming_the_value(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Demo(**kwargs)


def test_values_are_coerced_and_round_trip():
    d = Demo(gain=2, count=4.0)
    assert d.gain == 2.0 and isinstance(d.gain, float) and d.count == 4
    assert S.to_dict(d) == {'gain': 2.0, 'count': 4, 'mode': 'a', 'flag': False,
                            'limit': None}
    assert S.from_mapping(Demo, {'gain': 3.0}).gain == 3.0
    with pytest.raises(ConfigError, match=r"unknown settings \['bogus'\]"):
        S.from_mapping(Demo, {'bogus': 1})


def test_cli_options_come_from_the_fields():
    parser = argparse.ArgumentParser()
    S.add_options(parser, Demo)
    args = parser.parse_args(['--gain', '4', '--mode', 'b', '--flag'])
    d = S.options_of(args, Demo)
    assert (d.gain, d.mode, d.flag, d.count) == (4.0, 'b', True, 3)
    assert 'A gain [-] (default 1.5)' in parser.format_help()
    with pytest.raises(SystemExit):
        parser.parse_args(['--mode', 'z'])


def test_yaml_lists_every_node_setting_with_its_description():
    text = S.yaml_text((Demo(),))
    data = yaml.safe_load(text)['/**']['ros__parameters']
    assert data == {'gain': 1.5, 'count': 3, 'mode': 'a', 'limit': math.inf}
    assert '# A mode (one of a, b; read-only)' in text
    assert '# A gain [-] (range [0.0, 10.0]; changeable at run time)' in text


def test_the_shipped_estimator_yaml_is_the_generated_one():
    path = REPO / 'config' / 'force_estimator.yaml'
    assert path.read_text() == estimator_yaml(), \
        'regenerate: python -m grinding_force_estimator.nodes.settings > ' \
        'config/force_estimator.yaml'
    params = yaml.safe_load(path.read_text())['/**']['ros__parameters']
    names = [n for cls in (EstimatorNodeSettings, PipelineConfig)
             for n, _, spec in S.specs(cls) if spec.node]
    assert list(params) == names
    PipelineConfig(**{k: v for k, v in params.items() if k in
                      {n for n, _, _ in S.specs(PipelineConfig)}})
    EstimatorNodeSettings(**{k: v for k, v in params.items()
                             if k in {n for n, _, _ in S.specs(EstimatorNodeSettings)}})
