"""The demo's analysis (demo/analysis.py) on constructed recordings with known errors: the
contact phase, the force and feedback errors, the acceptance targets and the table."""

import numpy as np
import pytest

from grinding_force_estimator.demo.analysis import (LIFT_OFF_S, analyse, check_targets,
                                                   contact_mask, contact_phase, summary_table)
from grinding_force_estimator.demo.config import DemoConfig, RunData

from demo_shared import SHORT, recording


def test_contact_mask_is_the_strokes_less_touch_down_and_lift_off():
    cfg = DemoConfig(**SHORT)
    data, mask = recording(cfg, 3.0, 0.0)
    (t0, t1), = cfg.path().stroke_windows_s(cfg.feed_m_per_s)
    t = (data.stamps_ns - data.path_start_ns) * 1e-9
    # the follower on schedule: the stroke's time window less settle_s and LIFT_OFF_S
    assert mask.sum() == pytest.approx((t1 - t0 - cfg.settle_s - LIFT_OFF_S) * 1000, abs=2)
    assert t[mask].min() >= t0 + cfg.settle_s - 0.002
    assert t[mask].max() <= t1 - LIFT_OFF_S + 0.002


def test_contact_mask_follows_a_carrier_that_pauses_and_loses_time():
    """A follower that holds 0.4 s mid-stroke (held steps) and then 0.3 s more before the
    stroke (a state gap it does not catch up) grinds 0.7 s behind the schedule: it is judged
    where it grinds, so the contact phase moves with it and grows by the pause."""
    cfg = DemoConfig(**SHORT)
    data, mask = recording(cfg, 3.0, 0.0)
    pos = data.position
    (t0, t1), = cfg.path().stroke_windows_s(cfg.feed_m_per_s)
    i0, i_mid = int(0.5 * t0 * 1000), int((t0 + t1) * 500)
    late = np.vstack([pos[:i0], np.repeat(pos[i0:i0 + 1], 300, axis=0), pos[i0:i_mid],
                      np.repeat(pos[i_mid:i_mid + 1], 400, axis=0), pos[i_mid:]])
    n = late.shape[0]
    stamps = data.stamps_ns[0] + np.arange(n, dtype=np.int64) * 1_000_000
    moved = RunData(stamps_ns=stamps, wrist=np.zeros((n, 6)), reference=np.zeros((n, 6)),
                    estimate=np.full(n, np.nan), feedback=np.zeros(n), position=late,
                    spindle_hz=np.full(n, 250.0), path_start_ns=int(stamps[0]), stats={})
    m2 = contact_mask(moved, cfg)
    assert m2.sum() == mask.sum() + 400
    t = (stamps - stamps[0]) * 1e-9
    t_on_time = (data.stamps_ns[mask] - data.path_start_ns) * 1e-9
    assert t[m2].min() == pytest.approx(t_on_time.min() + 0.3, abs=0.002)
    assert t[m2].max() == pytest.approx(t_on_time.max() + 0.7, abs=0.002)
    # the same carrier scored by the clock: 0.3 s of the stroke's window in the air
    before = (t >= t0 + cfg.settle_s) & (t < t0 + cfg.settle_s + 0.3) & ~m2
    assert before.sum() >= 290


def test_analyse_measures_the_known_errors():
    cfg = DemoConfig(**SHORT)
    data, mask = recording(cfg, cfg.force_command_n - 0.25, 0.5)
    m, dmap = analyse(data, cfg)
    assert m['contact_samples'] == mask.sum()
    assert m['rmse_n'] == pytest.approx(0.25) and m['mean_error_n'] == pytest.approx(-0.25)
    assert m['max_error_n'] == pytest.approx(0.25)
    assert m['feedback_mean_error_n'] == pytest.approx(0.5)
    assert m['mean_force_n'] == pytest.approx(2.75) and m['mean_spindle_hz'] == 250.0
    assert m['depth_mean_um'] > 0 and dmap.depth_m.max() > 0
    assert m['mode'] == 'test' and m['real_time_factor'] is None   # non-finite -> None
    # twice the force at the same speed grinds twice as deep (Preston)
    deeper, _ = analyse(recording(cfg, 2 * (cfg.force_command_n - 0.25), 0.5)[0], cfg)
    assert deeper['depth_mean_um'] == pytest.approx(2 * m['depth_mean_um'], rel=1e-6)


def _run(fb, off, rmse, depth, rtf=1.0, late=0.0):
    return {'name': f'{fb}_{off}', 'feedback': fb, 'offset_n': off, 'rmse_n': rmse,
            'mean_error_n': -rmse, 'max_error_n': 2 * rmse, 'feedback_rmse_n': 0.1,
            'depth_mean_um': depth, 'depth_std_um': 1.0, 'depth_map_max_um': 2 * depth,
            'real_time_factor': rtf, 'late_steps_fraction': late}


def test_check_targets_ratios_and_verdicts():
    cfg = DemoConfig()
    runs = [_run('conventional', 0.0, 0.12, 54.0), _run('estimated', 0.0, 0.15, 53.0),
            _run('conventional', 2.0, 2.2, 18.0),
            _run('estimated', 2.0, 0.5, 48.0, rtf=0.97, late=0.02)]
    t = check_targets(runs, cfg)
    assert t['offset_rmse_ratio']['value'] == pytest.approx(0.5 / 2.2)
    assert t['offset_rmse_ratio']['ok'] is True
    assert t['no_offset_rmse_ratio']['value'] == pytest.approx(0.15 / 0.12)
    assert t['no_offset_rmse_ratio']['ok'] is True
    assert t['conventional_depth_ratio_offset_vs_none']['value'] == pytest.approx(18 / 54)
    assert t['conventional_depth_ratio_offset_vs_none']['ok'] is None      # information
    assert t['real_time_factor_min'] == {'value': 0.97, 'limit': '>= 0.95', 'ok': True}
    assert t['late_steps_fraction_max']['value'] == 0.02
    assert t['late_steps_fraction_max']['ok'] is False
    runs[3]['rmse_n'] = 1.0                                # 0.45 x conventional: missed
    assert check_targets(runs, cfg)['offset_rmse_ratio']['ok'] is False
    runs[0]['real_time_factor'] = None                     # offline: no real-time target
    assert 'real_time_factor_min' not in check_targets(runs, cfg)


def test_offset_and_drift_against_the_clean_run():
    cfg = DemoConfig(drift_n_per_s=0.05)
    drift = dict(_run('estimated', 0.0, 0.125, 50.0), drift_n_per_s=0.05,
                 name='estimated_drift')
    runs = [_run('estimated', 0.0, 0.12, 53.0), _run('estimated', 2.0, 0.13, 48.0), drift]
    t = check_targets(runs, cfg)
    assert t['estimated_offset_vs_clean_rmse']['value'] == pytest.approx(0.13 / 0.12)
    assert t['estimated_offset_vs_clean_rmse']['ok'] is True            # <= 1.1x
    assert t['estimated_drift_vs_clean_rmse']['value'] == pytest.approx(0.125 / 0.12)
    assert t['estimated_offset_vs_clean_mean_error']['value'] == pytest.approx(0.01)
    assert t['estimated_offset_vs_clean_mean_error']['ok'] is True
    drift['mean_error_n'] = -0.2                                        # 0.08 N lower
    drift['rmse_n'] = 0.14                                              # 1.17x
    t = check_targets(runs, cfg)
    assert t['estimated_drift_vs_clean_mean_error']['ok'] is False
    assert t['estimated_drift_vs_clean_rmse']['ok'] is False
    # the drift run is not taken for the clean one (both have no offset)
    assert t['estimated_offset_vs_clean_rmse']['value'] == pytest.approx(0.13 / 0.12)


def test_summary_table_one_line_per_run():
    runs = [_run('conventional', 0.0, 0.12, 54.0), _run('estimated', 2.0, 0.5, 48.0)]
    runs[1]['real_time_factor'] = None
    runs[1]['lifted_samples'] = 1250
    lines = summary_table(runs).splitlines()
    assert len(lines) == 4 and all(ln.count('|') == 20 for ln in lines)
    assert lines[3].endswith('| 1.25 |') and lines[2].endswith('| 0.00 |')
    assert lines[2].startswith('| conventional_0.0 | conventional | 0 | 0 | 0.120 | -0.120 |')
    assert '| 48.0 |' in lines[3] and '| - |' in lines[3]


def test_max_force_over_the_path_and_its_target():
    """The largest reference force along the path (touch-downs too) against the command:
    a busy host's overshoot shows, the target is <= 1.5 x the command."""
    cfg = DemoConfig(**SHORT)
    data, mask = recording(cfg, cfg.force_command_n, 0.0)
    m, _ = analyse(data, cfg)
    assert m['max_force_n'] == pytest.approx(cfg.force_command_n)
    sel = data.stamps_ns >= data.path_start_ns
    data.reference[sel.nonzero()[0][5], 2] = 12.5               # one spike, outside contact
    m, _ = analyse(data, cfg)
    assert m['max_force_n'] == 12.5 and m['max_force_ratio'] == pytest.approx(12.5 / 3.0)
    runs = [dict(_run('estimated', 0.0, 0.1, 50.0), max_force_ratio=1.2)]
    assert check_targets(runs, cfg)['max_force_ratio_max'] == \
        {'value': 1.2, 'limit': '<= 1.5', 'ok': True}
    runs.append(dict(_run('estimated', 0.0, 0.1, 50.0), max_force_ratio=m['max_force_ratio']))
    assert check_targets(runs, cfg)['max_force_ratio_max']['ok'] is False


def test_contact_phase_starts_at_the_touch_down_and_leaves_a_retract_out_but_counts_it():
    """The z axis under force control lags its command: the carrier comes down 1.5 mm along
    the stroke. The settling time runs from that touch-down. A retract mid-stroke lifts it
    5 mm: over the stroke but in the air, left out of the phase and counted as lifted."""
    cfg = DemoConfig(**SHORT)
    data, mask = recording(cfg, 3.0, 0.0)
    path = cfg.path()
    stroke, along = path.stroke_progress(data.position[:, :2])
    pos = data.position.copy()
    on0 = (stroke == 0) & (along < 1.5e-3)
    pos[on0, 2] = 1.5e-3 - along[on0]                  # still coming down until 1.5 mm along
    td = np.flatnonzero(on0)[-1] + 1
    up = (stroke == 0) & (along > 0.7 * path.stroke_lengths_m()[0])
    pos[up, 2] = 5e-3                                  # retracted above the stroke
    lagged = RunData(**{**data.__dict__, 'position': pos})
    m2, lifted = contact_phase(lagged, cfg)
    t = (data.stamps_ns - data.path_start_ns) * 1e-9
    assert t[m2].min() == pytest.approx(t[td] + cfg.settle_s, abs=0.002)
    assert not (m2 & up).any() and lifted.sum() == (up & mask).sum() > 100
    m, _ = analyse(lagged, cfg)
    assert m['lifted_samples'] == lifted.sum() and m['contact_samples'] == m2.sum()
    # a tool that never comes down is scored from twice the settling travel along the stroke
    pos[:, 2] = np.maximum(pos[:, 2], 1e-3)
    never, _ = contact_phase(RunData(**{**data.__dict__, 'position': pos}), cfg)
    first = along[never].min()
    assert first == pytest.approx(2 * cfg.settle_s * cfg.feed_m_per_s, abs=1e-5)


def test_a_wiggle_at_the_surface_before_a_short_lift_is_no_touch_down():
    """A carrier that enters the stroke at the surface, crosses it by 0.01 mm (noise), rises
    0.5 mm (below half the lift height: not "in the air") and only then comes down: the
    touch-down is the descent from above, not the wiggle, so the tool above the surface is
    not scored against the force command (it was: 0.7 s at 0 N in the 5 N drift run)."""
    cfg = DemoConfig(**SHORT)
    data, _ = recording(cfg, 3.0, 0.0)
    path = cfg.path()
    stroke, along = path.stroke_progress(data.position[:, :2])
    pos = data.position.copy()
    on0 = np.flatnonzero(stroke == 0)
    a = along[on0]
    z = np.where(a < 2.5e-3, 0.5e-3 * np.sin(np.pi * a / 2.5e-3), 0.0)   # the short lift
    z[:40] = np.where(np.arange(40) % 2, -1e-5, 1e-5)                   # the wiggle
    pos[on0, 2] = z
    m2, lifted = contact_phase(RunData(**{**data.__dict__, 'position': pos}), cfg)
    assert not (m2 & (pos[:, 2] > 1e-5)).any() and not lifted.any()
    # here the touch-down (2.5 mm along) plus settle_s comes after twice the settling travel
    assert along[m2].min() == pytest.approx(2 * cfg.settle_s * cfg.feed_m_per_s, abs=1e-5)


def test_busy_runs_are_judged_against_their_idle_reference():
    """Each busy run: max force <= 1.5x and RMSE <= 2x the idle run of the same session, or a
    clean stop (a retract, with its reason) without an overshoot before it."""
    def run(name, busy, rmse, peak=1.05, retract=''):
        r = _run('estimated', 0.0, rmse, 54.0)
        r.update(name=name, busy_loops=busy, max_force_ratio=peak,
                 controller_retract=retract)
        return r
    runs = [run('e_idle', 0, 0.12), run('e_1', 2, 0.23), run('e_2', 2, 0.67, retract='late steps'),
            run('e_3', 2, 0.30), run('e_4', 2, 0.13, peak=1.6, retract='watchdog'),
            run('c_idle', 0, 0.10)]
    runs[-1]['feedback'] = 'conventional'
    t = check_targets(runs, DemoConfig())['busy_runs']
    assert t['runs'] == {'e_1': 'ok: RMSE 1.92x idle',
                         'e_2': 'stopped: late steps (RMSE 5.58x idle)',
                         'e_3': 'MISSED: RMSE 2.50x idle, no stop',
                         'e_4': 'MISSED: max force 1.60x the command'}
    assert t['value'] == 0.5 and t['ok'] is False
    # no idle reference (or no busy run): no verdict
    assert 'busy_runs' not in check_targets(runs[1:5], DemoConfig())
    assert 'busy_runs' not in check_targets([runs[0]], DemoConfig())
