"""Settings with their default, range and description, declared once.

A component's settings are one frozen dataclass whose fields are made with :func:`setting`;
:func:`validate` (called by the dataclass's ``__post_init__``) checks and coerces every value,
and the node's parameter declarations (:mod:`grinding_force_estimator.nodes.params`), the
shipped YAML (:func:`yaml_text`, checked against ``config/*.yaml`` in the tests), the ``gfe``
options (:func:`add_options`) and the model metadata are derived from the same fields. So a
default, a range or a description exists in one place only.

Types: ``float`` fields accept integers too (``saturation_n:=50``), ``int`` fields accept only
integers, ``str`` fields with ``choices`` one of them, ``bool`` fields booleans. A bad value
raises :class:`~grinding_force_estimator.errors.ConfigError` naming the field and the value.
"""

import dataclasses
import math

from grinding_force_estimator.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Spec:
    """What a field declares: ``kind`` (float, int, str, bool), ``description`` (with the
    unit), ``low``/``high`` (inclusive range, None: open), ``choices``, ``read_only`` (a node
    parameter fixed at start-up), ``node`` (declared as a node parameter), ``cli`` (a ``gfe``
    option), ``allow_inf`` (float: +-inf allowed, written as ``.inf`` in YAML)."""

    kind: type
    description: str
    low: object = None
    high: object = None
    choices: tuple = None
    read_only: bool = False
    node: bool = True
    cli: bool = True
    allow_inf: bool = False


def setting(default, description, *, low=None, high=None, choices=None, read_only=False,
            node=True, cli=True, allow_inf=False, kind=None):
    """A dataclass field with its :class:`Spec` in the field's metadata."""
    kind = kind or type(default)
    if kind not in (float, int, str, bool):
        raise ConfigError(f'setting kind {kind!r}: expected float, int, str or bool')
    spec = Spec(kind, description, low, high, tuple(choices) if choices else None, read_only,
                node, cli, allow_inf)
    return dataclasses.field(default=default, metadata={'spec': spec})


def specs(cls_or_obj):
    """``[(name, default, Spec)]`` of a settings dataclass, in declaration order."""
    return [(f.name, f.default, f.metadata['spec']) for f in dataclasses.fields(cls_or_obj)
            if 'spec' in f.metadata]


def check(name, value, spec, owner=''):
    """``value`` checked against ``spec`` and coerced (int -> float for float fields)."""
    where = f'{owner}.{name}' if owner else name
    kind = spec.kind
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{where}={value!r}: must be a number')
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and not spec.allow_inf):
            raise ConfigError(f'{where}={value!r}: must be a finite number')
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError(f'{where}={value!r}: must be an integer')
    elif kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f'{where}={value!r}: must be true or false')
    elif not isinstance(value, str):
        raise ConfigError(f'{where}={value!r}: must be a string')
    if spec.choices is not None and value not in spec.choices:
        raise ConfigError(f'{where}={value!r}: expected one of {spec.choices}')
    if spec.low is not None and value < spec.low:
        raise ConfigError(f'{where}={value!r}: must be >= {spec.low}')
    if spec.high is not None and value > spec.high:
        raise ConfigError(f'{where}={value!r}: must be <= {spec.high}')
    return value


def validate(obj):
    """Check and coerce every field of a frozen settings dataclass in place (call it from
    ``__post_init__``)."""
    owner = type(obj).__name__
    for name, _, spec in specs(obj):
        object.__setattr__(obj, name, check(name, getattr(obj, name), spec, owner))


def from_mapping(cls, data, what='settings'):
    """``cls(**data)`` refusing unknown keys (:class:`ConfigError` naming them)."""
    if not isinstance(data, dict):
        raise ConfigError(f'{what} must be a mapping, got {type(data).__name__}')
    known = {name for name, _, _ in specs(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f'unknown {what} {unknown}; known: {sorted(known)}')
    return cls(**data)


def to_dict(obj):
    """The settings as a plain dict (JSON: infinite floats become None)."""
    out = {}
    for name, _, spec in specs(obj):
        v = getattr(obj, name)
        out[name] = None if isinstance(v, float) and math.isinf(v) else v
    return out


# ----- derived forms -----------------------------------------------------------------------
def _yaml_value(v):
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        if math.isinf(v):
            return '.inf' if v > 0 else '-.inf'
        return repr(v)
    if isinstance(v, int):
        return str(v)
    return f"'{v}'"


def _wrap(text, width, prefix):
    lines, line = [], prefix
    for word in text.split():
        if len(line) + 1 + len(word) > width and line.strip() != '#':
            lines.append(line)
            line = prefix
        line = f'{line} {word}'
    lines.append(line)
    return lines


def describe(spec):
    """One line: the description plus range, choices and the read-only flag."""
    extra = []
    if spec.choices:
        extra.append('one of ' + ', '.join(spec.choices))
    if spec.low is not None and spec.high is not None:
        extra.append(f'range [{spec.low}, {spec.high}]')
    elif spec.low is not None:
        extra.append(f'>= {spec.low}')
    elif spec.high is not None:
        extra.append(f'<= {spec.high}')
    extra.append('read-only' if spec.read_only else 'changeable at run time')
    return f'{spec.description} ({"; ".join(extra)})'


def yaml_text(groups, node_key='/**', header=''):
    """A commented ROS 2 parameter file: ``groups`` is a sequence of settings dataclass
    instances (their node parameters, in order). ``node_key`` ``'/**'`` applies it to any
    node name in any namespace."""
    lines = [f'# {h}'.rstrip() for h in header.splitlines()]
    lines += [f'{node_key}:', '  ros__parameters:']
    for obj in groups:
        for name, _, spec in specs(obj):
            if not spec.node:
                continue
            lines += _wrap(describe(spec), 99, '    #')
            lines.append(f'    {name}: {_yaml_value(getattr(obj, name))}')
    return '\n'.join(lines) + '\n'


def add_options(parser, cls, names=None):
    """Add ``--name-with-dashes`` options for the ``cli`` fields of ``cls`` (or ``names``):
    typed, with choices and the default and description in the help. The parsed values are
    collected by :func:`options_of`."""
    for name, default, spec in specs(cls):
        if not spec.cli or (names is not None and name not in names):
            continue
        flag = '--' + name.replace('_', '-')
        kwargs = {'dest': f'setting_{name}', 'default': None,
                  'help': f'{spec.description} (default {_yaml_value(default)})'}
        if spec.kind is bool:
            kwargs['action'] = 'store_true'
        else:
            kwargs['type'] = spec.kind
            kwargs['metavar'] = name.upper()
            if spec.choices:
                kwargs['choices'] = spec.choices
        parser.add_argument(flag, **kwargs)


def options_of(args, cls):
    """``cls`` built from the options of :func:`add_options` given on the command line (the
    others keep their defaults)."""
    given = {name: getattr(args, f'setting_{name}') for name, _, _ in specs(cls)
             if getattr(args, f'setting_{name}', None) is not None}
    return cls(**given)
