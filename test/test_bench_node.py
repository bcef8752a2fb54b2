"""``gfe bench node`` runs (a short run, no timing asserted: performance goals live in the
benchmark's own output): the estimator's compute time and its EstimatorPipeline.step time come
from its /diagnostics side by side, with RSS and start-up time, and with ``--validity`` every
output's ~/validity arrives too."""

import json
import math

import pytest

from grinding_force_estimator.cli import main

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_bench_reports_compute_beside_the_pipeline_step(tmp_path):
    out = tmp_path / 'bench.json'
    assert main(['bench', 'node', '--duration', '2', '--nodes', 'estimator', '--validity',
                 '--json', str(out)]) == 0
    r = json.loads(out.read_text())
    e = r['estimator']
    assert e['lost'] == 0 and e['received'] == e['sent'] == 3000
    assert e['validity_received'] == e['sent'] and r['validity_subscribed'] is True
    assert e['compute_periods'] >= 1
    for key in ('compute_p50_us', 'step_p50_us', 'hot_step_p50_us', 'rss_mb', 'startup_s'):
        assert math.isfinite(e[key]) and e[key] > 0, key
    # the step is part of the callback, so it cannot take longer than the whole callback
    assert e['step_p50_us'] < e['compute_p50_us']
    assert e['compute_over_step'] == pytest.approx(e['compute_p50_us'] / e['step_p50_us'])
    assert e['around_step_p50_us'] == pytest.approx(e['compute_p50_us'] - e['step_p50_us'])
    assert 'relay' not in r
