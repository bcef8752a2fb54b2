"""Helpers every experiment of the reproduction shares: progress, rounding for the report and
the cache key of simulated trials."""

import hashlib
import json
import math

def rounded(x, nd=4):
    """``x`` rounded to ``nd`` decimals for the report; None for None or a non-finite value."""
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def num(x):
    """A table cell: ``x`` with three decimals, '-' for None."""
    return '-' if x is None else f'{x:.3f}'


def fmt_n(x):
    """A force in a progress line or a table: '0.123 N', '-' for None."""
    return '-' if x is None else f'{x:.3f} N'


def simulator_key(n, duration, period_s):
    """A cache key [16 hex digits] of ``n`` simulated trials of ``duration`` [s] with command
    steps every ``period_s`` [s]: it changes with the simulator's source (physics, scenarios,
    sensor), so that a changed simulator invalidates the cache."""
    import inspect
    from grinding_force_estimator.sim import physics, scenarios, sensor
    h = hashlib.sha256(json.dumps({'n': n, 'duration_s': duration, 'period_s': period_s,
                                   'version': 1}).encode())
    for mod in (physics, scenarios, sensor):   # a changed simulator invalidates the cache
        h.update(inspect.getsource(mod).encode())
    return h.hexdigest()[:16]
