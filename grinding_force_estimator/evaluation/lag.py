"""Step response of an estimator: delay to 50 % and 90 % of a force step, and overshoot.

The contact force itself does not step instantly (the impedance loop and the spindle's inertia
shape it), so every number is relative to the reference sensor's own response to the same
command step: ``delay_50_s = t50(estimate) - t50(reference)``, likewise at 90 %. Each signal is
normalised by its own settled levels before and after the step (the mean of the last 20 % of
each interval), so that a constant offset, which is the subject of the accuracy tables, does not
count as lag here. Overshoot: the largest excursion beyond the signal's own final level, as a
fraction of its step size.
"""

import numpy as np

from grinding_force_estimator.errors import InputError


def _levels(x, start, stop):
    n = stop - start
    return float(np.mean(x[stop - max(1, n // 5):stop]))


def _crossing(x, start, stop, a, b, frac):
    """First index in [start, stop) where x has moved ``frac`` of the way from a to b."""
    if b == a:
        return None
    prog = (x[start:stop] - a) / (b - a)
    hit = np.flatnonzero(prog >= frac)
    return None if hit.size == 0 else start + int(hit[0])


def step_response(reference, estimate, step_indices, sample_rate_hz=1000.0):
    """Lag metrics of ``estimate`` against ``reference`` over the command steps.

    ``reference``, ``estimate``: per-sample force [N] ``[shape=(n,)]`` on the same time base
    (NaN where the estimate is not available); ``step_indices``: sample index of each command
    step (the interval of step ``k`` runs to step ``k + 1``; the first step needs a settled
    interval before it). Returns a dict: ``delay_50_s``, ``delay_90_s`` (mean over steps),
    ``overshoot`` (mean fraction), ``steps`` (how many were measured), ``per_step`` list.
    """
    reference = np.asarray(reference, dtype=np.float64)
    estimate = np.asarray(estimate, dtype=np.float64)
    if reference.shape != estimate.shape or reference.ndim != 1:
        raise InputError(f'reference {reference.shape} and estimate {estimate.shape} must be '
                         'two 1-D signals of the same length')
    steps = [int(i) for i in step_indices]
    if len(steps) < 2 or any(b <= a for a, b in zip(steps, steps[1:])):
        raise InputError(f'step_indices={steps}: need at least two increasing indices')
    bounds = steps + [reference.size]
    per_step = []
    for k in range(1, len(steps)):
        prev, start, stop = bounds[k - 1], bounds[k], bounds[k + 1]
        if stop - start < 10 or not np.isfinite(estimate[prev:stop]).all():
            continue
        row = {}
        for name, x in (('reference', reference), ('estimate', estimate)):
            a, b = _levels(x, prev, start), _levels(x, start, stop)
            t50 = _crossing(x, start, stop, a, b, 0.5)
            t90 = _crossing(x, start, stop, a, b, 0.9)
            over = np.max((x[start:stop] - b) * np.sign(b - a)) / abs(b - a) if b != a else 0.0
            row[name] = (t50, t90, max(0.0, float(over)))
        if None in row['reference'][:2] or None in row['estimate'][:2]:
            continue
        per_step.append({
            'delay_50_s': (row['estimate'][0] - row['reference'][0]) / sample_rate_hz,
            'delay_90_s': (row['estimate'][1] - row['reference'][1]) / sample_rate_hz,
            'overshoot': row['estimate'][2],
            'reference_rise_50_s': (row['reference'][0] - start) / sample_rate_hz,
        })
    if not per_step:
        return {'delay_50_s': None, 'delay_90_s': None, 'overshoot': None, 'steps': 0,
                'per_step': []}
    mean = {k: float(np.mean([s[k] for s in per_step])) for k in per_step[0]}
    return {'delay_50_s': mean['delay_50_s'], 'delay_90_s': mean['delay_90_s'],
            'overshoot': mean['overshoot'], 'steps': len(per_step), 'per_step': per_step}
