"""``tables.md``: the reproduction's tables beside the paper's, in the paper's layout."""

from grinding_force_estimator.experiments import drift, floor, heldout, law
from grinding_force_estimator.experiments.air import AIR_MODEL
from grinding_force_estimator.experiments.cases import REPORT_MODELS
from grinding_force_estimator.experiments.common import fmt_n, num
from grinding_force_estimator.experiments.frequency import METHOD_TITLES, METHODS
from grinding_force_estimator.experiments.lag import LAG_MODELS
from grinding_force_estimator.experiments.low_band import ABLATION_CASES, ABLATION_K
from grinding_force_estimator.experiments.paper import CASE_TITLES, CASES, MODEL_TITLES, PAPER


def _cell(ours, paper):
    o = '-' if ours is None else f'{ours:.3f}'
    p = '-' if paper is None else f'{paper:.3f}'
    return f'{o} ({p})'


def tables_markdown(report):
    """Our tables beside the paper's (in parentheses), in the paper's layout."""
    lines = [f'# Reproduction ({report["mode"]} run)', '',
             'RMSE [N] against the reference force over the contact phase of the test trials; '
             'ours first, the paper\'s in parentheses. Models trained on Data1 only.', '',
             '## Table: RMSE of the estimators, cases a) to d)', '',
             '| case | ' + ' | '.join(MODEL_TITLES[m] for m in REPORT_MODELS) + ' |',
             '|---|' + '---|' * len(REPORT_MODELS)]
    for case in CASES:
        lines.append(f'| {CASE_TITLES[case]} | ' + ' | '.join(
            _cell(report['rmse'][case].get(m), PAPER['rmse'][case].get(m))
            for m in REPORT_MODELS) + ' |')
    lines += ['', 'fused: the low-passed wrist force minus a bias learned from CNN+MS trained '
              'with in-air windows, applied only once it is judged an offset (above 8x the MS '
              'model\'s validation RMSE; withdrawn below 4x; 4x / 2x for a model trained with '
              'the spectral shift; a later change of the decision faded over 0.2 s) (not in '
              'the paper; no paper value).']
    lines += ['', '## Table: low-band deletion (CNN+MS, k lowest mel bands removed), RMSE [N]',
              '', '| case | ' + ' | '.join('none' if k == 0 else str(k) for k in ABLATION_K)
              + ' |', '|---|' + '---|' * len(ABLATION_K)]
    for case in ABLATION_CASES:
        lines.append(f'| {case}) | ' + ' | '.join(
            _cell(report['low_band_deletion'][case][str(k)],
                  PAPER['low_band_deletion'][case][str(k)]) for k in ABLATION_K) + ' |')
    lines += ['', '## Table: frequency-analysis methods, RMSE [N] (paper values where the '
              'design notes give them)', '',
              '| case | ' + ' | '.join(METHOD_TITLES[m] for m in METHODS) + ' |',
              '|---|' + '---|' * len(METHODS)]
    for case in CASES:
        lines.append(f'| {case}) | ' + ' | '.join(
            _cell(report['frequency_methods'][case][m], PAPER['frequency_methods'][case][m])
            for m in METHODS) + ' |')
    lines += ['', '## MAE and maximum error [N] (ours)', '',
              '| case | ' + ' | '.join(f'{MODEL_TITLES[m]} MAE / max' for m in REPORT_MODELS)
              + ' |', '|---|' + '---|' * len(REPORT_MODELS)]
    for case in CASES:
        lines.append(f'| {case}) | ' + ' | '.join(
            f'{report["mae"][case][m]:.3f} / {report["max_error"][case][m]:.3f}'
            for m in REPORT_MODELS) + ' |')
    lines += ['', '## STFT framing padding (CNN+MS(LC)), RMSE [N]', '',
              '| case | reflection padding (used) | zero padding |', '|---|---|---|']
    for case in CASES:
        z = report['zero_padding'][case]
        lines.append(f'| {case}) | {z["cnn_ms_reflect"]:.3f} | {z["cnn_ms_zero_pad"]:.3f} |')
    am = report.get('air_model')
    if am:
        lines += ['', '## CNN+MS(LC) trained with in-air windows (the fused estimator\'s and the '
                  'shipped model), RMSE [N]', '',
                  '| case | CNN+MS (contact windows, paper) | CNN+MS + air windows |',
                  '|---|---|---|']
        for case in CASES:
            lines.append(f'| {case}) | {num(am[case]["cnn_ms"])} | '
                         f'{num(am[case][AIR_MODEL])} |')
    ts = report.get('tared_sensor_labels')
    if ts:
        lines += ['', '## Training without a reference sensor (CNN+MS(LC)), RMSE [N]', '',
                  '| case | reference labels | tared-sensor labels | ratio |', '|---|---|---|---|']
        for case in CASES:
            z = ts[case]
            lines.append(f'| {case}) | {num(z["cnn_ms_reference"])} | '
                         f'{num(z["cnn_ms_tared_sensor"])} | {num(z["ratio"])} |')
    lag = report.get('lag')
    if lag:
        medians = any('mean' in lag[m] for m in LAG_MODELS)
        lines += ['', f'## Lag: force steps 1.5 N <-> 4 N every {lag["period_s"]:g} s '
                  f'({lag["trials"]} trials), relative to the reference sensor', '']
        if medians:
            lines += ['Medians over the steps (means in parentheses); an estimate\'s crossing '
                      'counts once it stays beyond it for 20 ms.', '']
        lines += ['| model | delay 50 % [s] | delay 90 % [s] | overshoot | steps |',
                  '|---|---|---|---|---|']
        for m in LAG_MODELS:
            z = lag[m]
            mean = z.get('mean') or {}
            cells = [f'{num(z[k])} ({num(mean.get(k))})' if mean else num(z[k])
                     for k in ('delay_50_s', 'delay_90_s', 'overshoot')]
            lines.append(f'| {MODEL_TITLES[m]} | {" | ".join(cells)} | {z["steps"]} |')
    h = report.get('hysteresis')
    if h:
        lines += ['', '## Hysteresis test (nine alternating 100 N pushes)', '',
                  f'Residual after release: mean {fmt_n(h.get("residual_mean_n"))}, variance '
                  f'{"-" if h.get("residual_variance_n2") is None else h["residual_variance_n2"]}'
                  f' N^2 (paper: mean 4.31 N, variance 1.54).']
    if report.get('law_model'):
        lines += law.tables_lines(report['law_model'])
    if report.get('drift'):
        lines += [''] + drift.tables_markdown(report['drift']).split('\n')
    if report.get('frequency_floor'):
        lines += floor.floor_lines(report['frequency_floor'])
    if report.get('heldout_levels'):
        lines += [''] + heldout.tables_markdown(report['heldout_levels']).split('\n')
    lines += ['', '## The paper\'s claims on this run', '']
    for name, p in report['patterns'].items():
        lines.append(f'- [{"x" if p["holds"] else " "}] {name}: {p["detail"]}')
    lines.append('')
    return '\n'.join(lines)
