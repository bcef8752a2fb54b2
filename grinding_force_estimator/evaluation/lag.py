"""Step response of an estimator: delay to 50 % and 90 % of a force step, and overshoot.

The contact force itself does not step instantly (the impedance loop and the spindle's inertia
shape it), so every number is relative to the reference sensor's own response to the same
command step: ``delay_50_s = t50(estimate) - t50(reference)``, likewise at 90 %. Each signal is
normalised by its own settled levels before and after the step (the mean of the last 20 % of
each interval), so that a constant offset, which is the subject of the accuracy tables, does not
count as lag here. The estimate's crossing counts once it has stayed beyond the fraction for
:data:`HOLD_S` (a brief excursion, e.g. a bias decision switching, is not the response); the
reference's is its first (its runout vibration would otherwise delay it).
Overshoot: the largest excursion beyond the signal's own final level, as a fraction of its step
size. Summaries are medians over the steps (robust to one odd step) with the means beside
them, and every step's values are returned.
"""

import numpy as np

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ

#: How long a signal must stay beyond a fraction of the step for the crossing to count [s].
HOLD_S = 0.02
#: The per-step values summarised.
KEYS = ('delay_50_s', 'delay_90_s', 'overshoot')


def _levels(x, start, stop):
    n = stop - start
    return float(np.mean(x[stop - max(1, n // 5):stop]))


def _crossing(x, start, stop, a, b, frac, hold):
    """First index in [start, stop) from which x stays at least ``frac`` of the way from a to
    b for ``hold`` samples (or to ``stop``)."""
    if b == a:
        return None
    beyond = (x[start:stop] - a) / (b - a) >= frac
    if not beyond.any():
        return None
    idx = np.arange(beyond.size)
    below = np.flatnonzero(~beyond)
    nxt = np.searchsorted(below, idx)           # where the run beyond starting at idx ends
    if below.size:
        run_end = np.where(nxt < below.size, below[np.minimum(nxt, below.size - 1)],
                           beyond.size)
    else:
        run_end = np.full(beyond.size, beyond.size)
    ok = beyond & ((run_end - idx >= hold) | (run_end == beyond.size))
    hit = np.flatnonzero(ok)
    return None if hit.size == 0 else start + int(hit[0])


def step_response(reference, estimate, step_indices, sample_rate_hz=SAMPLE_RATE_HZ):
    """Lag metrics of ``estimate`` against ``reference`` over the command steps.

    ``reference``, ``estimate``: per-sample force [N] ``[shape=(n,)]`` on the same time base
    (NaN where the estimate is not available); ``step_indices``: sample index of each command
    step (the interval of step ``k`` runs to step ``k + 1``; the first step needs a settled
    interval before it). Returns a dict: ``delay_50_s``, ``delay_90_s`` [s] and ``overshoot``
    (fraction): medians over the steps; ``mean`` the same keys as means; ``steps`` (how many
    were measured); ``per_step`` every step's values.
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
    hold = max(1, int(round(HOLD_S * sample_rate_hz)))
    per_step = []
    for k in range(1, len(steps)):
        prev, start, stop = bounds[k - 1], bounds[k], bounds[k + 1]
        if stop - start < 10 or not np.isfinite(estimate[prev:stop]).all():
            continue
        row = {}
        for name, x, h in (('reference', reference, 1), ('estimate', estimate, hold)):
            a, b = _levels(x, prev, start), _levels(x, start, stop)
            t50 = _crossing(x, start, stop, a, b, 0.5, h)
            t90 = _crossing(x, start, stop, a, b, 0.9, h)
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
    return summarise(per_step)


def summarise(per_step):
    """Medians (and under ``mean`` the means) of :data:`KEYS` over ``per_step`` rows."""
    if not per_step:
        return {**dict.fromkeys(KEYS), 'mean': dict.fromkeys(KEYS), 'steps': 0,
                'per_step': []}
    values = {k: np.array([s[k] for s in per_step], dtype=np.float64) for k in KEYS}
    return {**{k: float(np.median(v)) for k, v in values.items()},
            'mean': {k: float(np.mean(v)) for k, v in values.items()},
            'steps': len(per_step), 'per_step': per_step}
