"""The committed full run (``results/full/report.json``, one consistent regeneration of
``gfe reproduce``) meets the fused estimator's targets: RMSE a) <= 1.2x CNN, b) and c) <= 1.2x
CNN+MS, d) <= 1.2x min(CNN, CNN+MS), and a 90 % delay on the force steps no worse than the
5 Hz low-pass's."""

import json

from conftest_ros import REPO


def test_the_committed_full_run_meets_the_fused_targets():
    report = json.loads((REPO / 'results' / 'full' / 'report.json').read_text())
    assert report['mode'] == 'full'
    rmse = report['rmse']
    assert rmse['a']['fused'] <= 1.2 * rmse['a']['cnn']
    for case in ('b', 'c'):
        assert rmse[case]['fused'] <= 1.2 * rmse[case]['cnn_ms'], case
    assert rmse['d']['fused'] <= 1.2 * min(rmse['d']['cnn'], rmse['d']['cnn_ms'])
    lag = report['lag']
    assert lag['fused']['steps'] == lag['lpf']['steps'] >= 12
    assert lag['fused']['delay_90_s'] <= lag['lpf']['delay_90_s']
    # the report's fused model is the one with the offset decision (hysteresis, fade)
    assert report['training']['fused']['fusion']['offset_fade_s'] > 0
