"""Every setting of every settings dataclass, at both edges of its range and beyond them: the
edge is accepted and kept, a value past it is refused with a message naming the field and
the value; every choice is accepted, anything else refused; every default is valid."""

import dataclasses
import importlib
import math
import pkgutil
import re

import pytest

import grinding_force_estimator as pkg
from grinding_force_estimator import settings as S
from grinding_force_estimator.errors import ConfigError

#: Settings dataclasses that must exist (a rename or a lost mechanism fails here).
EXPECTED = {'FeatureConfig', 'PipelineConfig', 'ValidityConfig', 'FusionConfig',
            'ControllerConfig', 'ImpedanceGains', 'TrainConfig', 'EstimatorNodeSettings'}


def _settings_classes():
    found = {}
    for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):
        if info.name.startswith(f'{pkg.__name__}.nodes.') and \
                info.name != f'{pkg.__name__}.nodes.settings':
            continue                        # the rclpy adapters: their settings live there
        module = importlib.import_module(info.name)
        for obj in vars(module).values():
            if isinstance(obj, type) and dataclasses.is_dataclass(obj) and \
                    obj.__module__ == module.__name__ and S.specs(obj):
                found[obj.__name__] = obj
    return found


CLASSES = _settings_classes()
CASES = [(name, field, default, spec) for name, cls in sorted(CLASSES.items())
         for field, default, spec in S.specs(cls)]


def test_the_settings_classes_are_found():
    assert EXPECTED <= set(CLASSES), EXPECTED - set(CLASSES)
    assert len(CASES) > 60


def _build(cls, field, value):
    return cls(**{field: value})


def _edge_value(spec, edge):
    if spec.kind is tuple:
        return [edge] * (spec.length or 1)
    return spec.kind(edge) if spec.kind is int else float(edge)


def _dependent(exc, field):
    """A refusal by a relation between settings (e.g. window >= frame), not by the field's
    own range: the edge conflicts with another field's default."""
    own = re.search(rf'\.{field}(\[\d+\])?=.*: must be (>=|<=) [-+0-9.e]+$', str(exc))
    return own is None


@pytest.mark.parametrize('name, field, default, spec', CASES,
                         ids=[f'{c[0]}.{c[1]}' for c in CASES])
def test_every_setting_at_and_beyond_its_edges(name, field, default, spec):
    cls = CLASSES[name]
    assert getattr(cls(), field) == default                 # the default is valid and kept
    checked = 0
    for edge, step in ((spec.low, -1), (spec.high, +1)):
        if edge is None or (isinstance(edge, float) and math.isinf(edge)):
            continue
        value = _edge_value(spec, edge)
        try:
            obj = _build(cls, field, value)
        except ConfigError as exc:
            if _dependent(exc, field):
                continue                    # the edge conflicts with another default
            raise
        got = getattr(obj, field)
        assert got == (tuple(value) if spec.kind is tuple else value)
        past = edge + step if spec.kind is int else edge + step * max(abs(edge), 1.0) * 1e-3
        with pytest.raises(ConfigError, match=rf'{name}\.{field}(\[0\])?='):
            _build(cls, field, _edge_value(spec, past))
        checked += 1
    if spec.choices:
        for choice in spec.choices:
            try:
                assert getattr(_build(cls, field, choice), field) == choice
            except ConfigError as exc:
                if not _dependent(exc, field):
                    raise
            checked += 1
        with pytest.raises(ConfigError, match=rf'{name}\.{field}=.*expected one of'):
            _build(cls, field, 'no-such-choice')
    if spec.kind in (float, int):
        with pytest.raises(ConfigError, match=rf'{name}\.{field}='):
            _build(cls, field, 'text')
    if not checked and spec.kind in (float, int) and spec.low is None and spec.high is None:
        pytest.skip(f'{name}.{field} has no range to test')
