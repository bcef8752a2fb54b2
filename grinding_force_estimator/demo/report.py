"""The demo's files: each run as a rosbag2 (mcap) directory, ``summary.json`` and
``summary.md`` (pure; no rclpy)."""

import json
from pathlib import Path

import numpy as np

from grinding_force_estimator.demo.analysis import LIFT_OFF_S, fmt, summary_table
from grinding_force_estimator.io import atomic, topics


def write_run_bag(path, data, metadata):
    """The run as a rosbag2 (mcap) directory: the recorded wrenches (with their receive
    times as log times) and the run's metadata; positions/spindle in ``<path>.npz``."""
    from grinding_force_estimator.io import bags
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    names = {'wrist': topics.WRIST, 'reference': topics.REFERENCE,
             'filtered': topics.FILTERED, 'command': '/carrier/force_command'}
    series = {}
    raw = data.series
    if raw:
        for key, topic in names.items():
            if raw.get(key) is not None and len(raw[key]):
                s = raw[key]
                order = np.argsort(s.log_times_ns, kind='stable')
                series[topic] = bags.WrenchSeries(s.stamps_ns[order], s.values[order],
                                                  s.frame_id, log_ns=s.log_times_ns[order])
    else:
        series[topics.WRIST] = bags.WrenchSeries(data.stamps_ns, data.wrist,
                                                     topics.FRAME_WRIST)
        series[topics.REFERENCE] = bags.WrenchSeries(data.stamps_ns, data.reference,
                                                         topics.FRAME_REFERENCE)
    bags.write_bag(path, series, metadata=metadata, overwrite=True)
    atomic.save_npz(Path(str(path) + '.npz'), compressed=True, stamps_ns=data.stamps_ns,
                    position=data.position, spindle_hz=data.spindle_hz,
                    feedback=data.feedback, estimate=data.estimate,
                    path_start_ns=data.path_start_ns)
    return path


def write_summary(out_dir, config, runs, targets, figures, extra):
    """``summary.json`` and ``summary.md`` in ``out_dir`` (atomic); returns both paths."""
    out_dir = Path(out_dir)
    doc = {'format': 'grinding_force_estimator.demo', 'version': 1,
           'config': config.to_dict(), 'runs': runs, 'targets': targets,
           'figures': figures}
    doc.update(extra)
    atomic.write_text(out_dir / 'summary.json', json.dumps(doc, indent=2, sort_keys=False) + '\n')
    lines = ['# gfe demo: grinding the letter "A", conventional vs estimated force feedback',
             '',
             f"Letter {config.height_m * 1000:g} x {config.width_m * 1000:g} mm, "
             f"{config.strokes} stroke(s), feed {config.feed_m_per_s * 1000:g} mm/s, force "
             f"command {config.force_command_n:g} N, offset error {config.offset_n:g} N, "
             f"estimator '{config.estimator}', mode {extra.get('mode', '?')}. Errors over the "
             f"contact phase (where the carrier is over a stroke and on the surface, from "
             f"{config.settle_s:g} s after its touch-down to {LIFT_OFF_S:g} s of feed before "
             "the stroke's end; lifted [s]: over a stroke but in the air, left out): "
             'reference force minus command; feedback RMSE: fed-back force minus reference. '
             'Depth along the stroke centre lines (2 mm at each end left out). See '
             'docs/demo.md.', '', summary_table(runs), '', '## Targets', '']
    for k, t in targets.items():
        ok = {True: 'yes', False: 'NO', None: '-'}[t['ok']]
        lines.append(f"- {k}: {fmt(t['value'])} (target {t['limit']}): {ok}")
        lines += [f'  - {name}: {v}' for name, v in t.get('runs', {}).items()]
    lines += ['', '## Figures', ''] + [f'![{f}]({f})' for f in figures]
    if extra.get('notes'):
        lines += ['', '## Notes', ''] + [f'- {n}' for n in extra['notes']]
    atomic.write_text(out_dir / 'summary.md', '\n'.join(lines) + '\n')
    return out_dir / 'summary.json', out_dir / 'summary.md'


def notes(config):
    """The notes every summary carries (what the errors compare, the estimator, the gains)."""
    return [
        'contact-force errors compare the reference sensor (under the workpiece) with the '
        'force command; feedback errors compare the fed-back signal with the reference.',
        'estimated feedback uses the ' + ('fused estimator (5 Hz low-pass of the wrist force '
                                          'minus a bias learned from the CNN+MS estimate)'
                                          if config.estimator == 'fused' else
                                          'CNN+MS estimate itself') + '.',
        'the gains are the paper\'s (control.ImpedanceGains defaults) in every run.',
    ]


def write_gitignore(out):
    """``out/.gitignore`` keeping the bags and logs out of git (unless it exists)."""
    p = Path(out) / '.gitignore'
    if not p.exists():
        atomic.write_text(p, '# bags, trajectories and node logs of gfe demo runs are not '
                          'committed\nbags/\nlogs/\n')
