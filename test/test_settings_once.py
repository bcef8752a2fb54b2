"""Every literal default of a settings dataclass lives in one place: no function of the package
restates one as the default of a parameter of the same name, and no two settings classes
declare the same setting with literal defaults of their own (one refers to a named constant
or to the other)."""

import ast
import dataclasses
import functools

from conftest_ros import REPO
from test_settings_edges import CLASSES

from grinding_force_estimator import settings as S

PKG = REPO / 'grinding_force_estimator'
#: Values too generic to be a shared setting (a 0, a 1, an empty string).
TRIVIAL = (0, 1, '', None)
#: Settings that share a name but not a meaning, with the reason.
EXCEPTIONS = {('TrainConfig', 'drop_low'): "-1 stands for the kind's own FeatureConfig.drop_low"}


def _literal(node):
    """The value of a literal default node (a number, a string, a negative number), else a
    marker that matches nothing."""
    if isinstance(node, ast.Constant) and not isinstance(node.value, bool):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and \
            isinstance(node.operand, ast.Constant):
        return -node.operand.value
    return NotImplemented


@functools.lru_cache(maxsize=1)
def _settings_literals():
    """``{field: {(class, literal default)}}`` of the defaults written as literals in the
    settings classes' source (a default taken from a named constant is not a literal)."""
    out = {}
    names = set(CLASSES)
    for path in PKG.rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ClassDef) or node.name not in names:
                continue
            for st in node.body:
                if not (isinstance(st, ast.AnnAssign) and isinstance(st.target, ast.Name)):
                    continue
                if (node.name, st.target.id) in EXCEPTIONS:
                    continue
                value = st.value
                if isinstance(value, ast.Call):                   # setting(default, ...)
                    func = value.func.attr if isinstance(value.func, ast.Attribute) else \
                        getattr(value.func, 'id', '')
                    if func not in ('setting', '_param') or not value.args:
                        continue
                    value = value.args[0]
                lit = _literal(value) if value is not None else NotImplemented
                if lit is not NotImplemented:
                    out.setdefault(st.target.id, set()).add((node.name, lit))
    return out


def _defaults():
    """``{field: {default}}`` of every settings class (the values, however written)."""
    out = {}
    for cls in CLASSES.values():
        for name, default, _ in S.specs(cls):
            out.setdefault(name, set()).add(default)
    return out


def test_no_function_restates_a_settings_default():
    defaults = _defaults()
    bad = []
    for path in PKG.rglob('*.py'):
        for fn in ast.walk(ast.parse(path.read_text())):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            a = fn.args
            pos = a.posonlyargs + a.args
            pairs = list(zip(pos[len(pos) - len(a.defaults):], a.defaults))
            pairs += [(k, d) for k, d in zip(a.kwonlyargs, a.kw_defaults) if d is not None]
            for arg, node in pairs:
                lit = _literal(node)
                if lit is NotImplemented or lit in TRIVIAL:
                    continue
                if lit in defaults.get(arg.arg, ()):
                    bad.append(f'{path.relative_to(REPO)}:{fn.lineno} {fn.name}('
                               f'{arg.arg}={lit!r})')
    assert not bad, bad


def test_no_setting_has_two_literal_defaults():
    twice = {name: sorted(owners) for name, owners in _settings_literals().items()
             if len({cls for cls, _ in owners}) > 1
             and any(v not in TRIVIAL for _, v in owners)}
    assert not twice, twice


def test_the_checks_see_a_restated_default():
    """The scanner itself: a literal equal to a settings default is found."""
    src = 'def f(sample_rate_hz=1000.0, window=512):\n    pass\n'
    fn = ast.parse(src).body[0]
    defaults = _defaults()
    found = [arg.arg for arg, node in zip(fn.args.args, fn.args.defaults)
             if _literal(node) in defaults.get(arg.arg, ())]
    assert found == ['sample_rate_hz', 'window']
    assert dataclasses.is_dataclass(CLASSES['FeatureConfig'])
