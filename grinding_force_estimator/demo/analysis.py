"""The demo's analysis of one run and of the four (pure numpy): the contact phase, the force
errors and the depth by Preston's law, the acceptance targets and the summary table."""

import math

import numpy as np

from grinding_force_estimator.demo import preston
from grinding_force_estimator.demo.config import FEEDBACKS, sensor_error


#: The end of each stroke left out of the contact phase, as time at the feed rate [s]: the
#: carrier lags its command by about 0.5-1.3 mm at 5 mm/s, and lifts off over that distance.
LIFT_OFF_S = 0.2
#: A touch-down comes from at least this fraction of the lift height above the surface (0.1 mm
#: of the default 5 mm lift; a carrier grinds 0.05-0.1 mm deep and wiggles by 0.01 mm).
TOUCH_DOWN_FROM = 0.02


def contact_phase(data, config, path=None):
    """The contact phase from where the carrier is (not from the clock): ``(mask, lifted)``,
    boolean ``[shape=(n,)]`` each.

    ``mask``: the carrier is over a stroke (:meth:`~letter.ToolPath.stroke_progress` of the
    measured x, y from the path's start) and not in the air (below half the path's lift
    height above the surface), from ``settle_s`` after it first came down to the surface on
    that stroke from :data:`TOUCH_DOWN_FROM` of the lift height above it (the touch-down; at
    the latest from twice the ``settle_s`` feed travel along it, so a tool that never
    presses is scored) to :data:`LIFT_OFF_S` of feed travel before
    the stroke's end (lift-off). A follower that pauses on held steps or loses time on state
    gaps grinds later than the schedule, and the z axis under force control lags its command
    by up to 2 mm along the stroke on a busy PC: each is judged where it grinds.

    ``lifted``: over a stroke, past its touch-down window, but in the air (a retract, or a
    tool that lost the surface by more than half the lift height): left out of ``mask`` and
    counted, so that it cannot hide.
    """
    path = path or config.path()
    sel = np.flatnonzero(data.stamps_ns >= data.path_start_ns)
    stroke, along = path.stroke_progress(data.position[sel, 0:2])
    z = data.position[sel, 2]
    t = (data.stamps_ns[sel] - data.path_start_ns) * 1e-9
    surface = float(path.points[:-1, 2][path.grind].min())
    lift = float(path.points[:, 2].max() - surface)
    air = z > surface + 0.5 * lift
    start_m = config.settle_s * config.feed_m_per_s
    on = np.zeros(sel.shape, dtype=bool)
    for k, length in enumerate(path.stroke_lengths_m()):
        idx = np.flatnonzero(stroke == k)
        if idx.size == 0:
            continue
        a, zk = along[idx], z[idx]
        settled = a >= 2.0 * start_m          # past the touch-down window
        # the touch-down: the first time at the surface after being clearly above it (a
        # carrier that enters the stroke at the surface and wiggles across it before a
        # short lift has not touched down yet)
        high = np.flatnonzero(zk > surface + TOUCH_DOWN_FROM * lift)
        if high.size:
            down = np.flatnonzero(zk[high[0]:] <= surface)
            if down.size:
                settled |= t[idx] >= t[idx[high[0] + down[0]]] + config.settle_s
        on[idx] = settled & (a <= length - LIFT_OFF_S * config.feed_m_per_s)
    mask = np.zeros(data.stamps_ns.shape, dtype=bool)
    lifted = np.zeros(data.stamps_ns.shape, dtype=bool)
    mask[sel] = on & ~air
    lifted[sel] = on & air
    return mask, lifted


def contact_mask(data, config, path=None):
    """The ``mask`` of :func:`contact_phase`."""
    return contact_phase(data, config, path)[0]


def _err_stats(e, prefix=''):
    if e.size == 0:
        return {f'{prefix}rmse_n': None, f'{prefix}mean_error_n': None,
                f'{prefix}max_error_n': None}
    return {f'{prefix}rmse_n': float(np.sqrt(np.mean(e ** 2))),
            f'{prefix}mean_error_n': float(np.mean(e)),
            f'{prefix}max_error_n': float(np.max(np.abs(e)))}


def analyse(data, config, extent_m=None):
    """Metrics of one run and its depth map: ``(metrics dict, preston.DepthMap)``.

    Force errors over the contact phase [N]: ``rmse_n``/``mean_error_n``/``max_error_n`` of the
    reference force minus the force command (what was ground), ``feedback_*`` of the fed-back
    force minus the reference (what the controller believed). The depth map stamps the
    reference force from the path's start to the end of the recording.
    """
    path = config.path()
    mask, lifted = contact_phase(data, config, path)
    ref = data.reference[:, 2]
    m = {'contact_samples': int(mask.sum()), 'lifted_samples': int(lifted.sum())}
    m.update(_err_stats(ref[mask] - config.force_command_n))
    fb = data.feedback[mask]
    ok = np.isfinite(fb)
    m.update(_err_stats(fb[ok] - ref[mask][ok], 'feedback_'))
    m['mean_force_n'] = float(ref[mask].mean()) if mask.any() else None
    sel = data.stamps_ns >= data.path_start_ns
    # the largest contact force anywhere along the path (touch-downs included) [N]
    m['max_force_n'] = float(ref[sel].max()) if sel.any() else None
    m['max_force_ratio'] = m['max_force_n'] / config.force_command_n \
        if m['max_force_n'] is not None else None
    if extent_m is None:
        xs = np.concatenate([s[:, 0] for s in path.strokes])
        ys = np.concatenate([s[:, 1] for s in path.strokes])
        extent_m = (xs.min(), xs.max(), ys.min(), ys.max())
    dmap = preston.depth_map(data.position[sel, 0:2], ref[sel], data.spindle_hz[sel],
                             extent_m=extent_m, params=config.preston_params)
    d = preston.depth_stats(dmap, path.strokes)
    m.update({f'depth_{k}': v for k, v in d.items()})
    m['mean_spindle_hz'] = float(data.spindle_hz[mask].mean()) if mask.any() else None
    m.update(data.stats)
    for k, v in list(m.items()):
        if isinstance(v, float) and not math.isfinite(v):
            m[k] = None
    return m, dmap


def check_targets(runs, config):
    """The demo's acceptance checks (docs/demo.md) as ``{name: {'value', 'limit', 'ok'}}``."""
    err = {(r['feedback'], sensor_error(r)): r for r in runs}
    by = {(fb, kind == 'offset'): r for (fb, kind), r in err.items() if kind != 'drift'}
    out = {}

    def ratio(a, b):
        if a is None or b is None or b == 0:
            return None
        return a / b
    if (('estimated', True) in by) and (('conventional', True) in by):
        v = ratio(by[('estimated', True)]['rmse_n'], by[('conventional', True)]['rmse_n'])
        out['offset_rmse_ratio'] = {'value': v, 'limit': '<= 0.35', 'ok': v is not None
                                    and v <= 0.35}
    if (('estimated', False) in by) and (('conventional', False) in by):
        v = ratio(by[('estimated', False)]['rmse_n'], by[('conventional', False)]['rmse_n'])
        out['no_offset_rmse_ratio'] = {'value': v, 'limit': '<= 1.5', 'ok': v is not None
                                       and v <= 1.5}
    for fb in FEEDBACKS:
        if (fb, True) in by and (fb, False) in by:
            v = ratio(by[(fb, True)]['depth_mean_um'], by[(fb, False)]['depth_mean_um'])
            out[f'{fb}_depth_ratio_offset_vs_none'] = {'value': v, 'limit': 'info',
                                                       'ok': None}
    clean = err.get(('estimated', 'clean'))
    for kind in ('offset', 'drift'):    # issue 20: as accurate as on a clean sensor
        r = err.get(('estimated', kind))
        if clean is None or r is None:
            continue
        v = ratio(r['rmse_n'], clean['rmse_n'])
        out[f'estimated_{kind}_vs_clean_rmse'] = {'value': v, 'limit': '<= 1.1',
                                                  'ok': v is not None and v <= 1.1}
        if r['mean_error_n'] is not None and clean['mean_error_n'] is not None:
            d = abs(r['mean_error_n'] - clean['mean_error_n'])
            out[f'estimated_{kind}_vs_clean_mean_error'] = {'value': d, 'limit': '<= 0.05',
                                                            'ok': d <= 0.05}
    rtfs = [r.get('real_time_factor') for r in runs]
    late = [r.get('late_steps_fraction') for r in runs]
    if all(v is not None for v in rtfs):
        out['real_time_factor_min'] = {'value': min(rtfs), 'limit': '>= 0.95',
                                       'ok': min(rtfs) >= 0.95}
    if all(v is not None for v in late):
        out['late_steps_fraction_max'] = {'value': max(late), 'limit': '< 0.01',
                                          'ok': max(late) < 0.01}
    peak = [r.get('max_force_ratio') for r in runs]
    if runs and all(v is not None for v in peak):
        out['max_force_ratio_max'] = {'value': max(peak), 'limit': '<= 1.5',
                                      'ok': max(peak) <= 1.5}
    verdicts = busy_verdicts(runs)
    if verdicts:
        good = sum(v.startswith('ok') or v.startswith('stopped') for v in verdicts.values())
        out['busy_runs'] = {'value': good / len(verdicts), 'limit': (
            f'each busy run: max force <= {BUSY_MAX_FORCE_RATIO:g}x the command and RMSE <= '
            f'{BUSY_RMSE_RATIO:g}x its idle run, or a clean stop with its reason'),
            'ok': good == len(verdicts), 'runs': verdicts}
    return out


#: Busy-PC runs (issue 21): the largest contact force against the command, and the RMSE
#: against the idle reference run of the same session.
BUSY_MAX_FORCE_RATIO, BUSY_RMSE_RATIO = 1.5, 2.0


def busy_verdicts(runs):
    """``{name: verdict}`` of each run with busy loops beside it (``busy_loops`` > 0) that has
    an idle reference (same feedback, offset and drift, ``busy_loops`` 0): 'ok' (max force
    <= 1.5x the command, RMSE <= 2x the idle run's), 'stopped: <reason>' (the safety layer
    retracted, with no overshoot before) or 'MISSED: <what>'."""
    def key(r):
        return r['feedback'], r['offset_n'], r.get('drift_n_per_s', 0.0)
    idle = {key(r): r for r in runs if r.get('busy_loops') == 0}
    out = {}
    for r in runs:
        ref = idle.get(key(r))
        if not r.get('busy_loops') or ref is None:
            continue
        peak, rmse, ref_rmse = r.get('max_force_ratio'), r.get('rmse_n'), ref.get('rmse_n')
        why = []
        if peak is None or peak > BUSY_MAX_FORCE_RATIO:
            why.append(f'max force {fmt(peak, ".2f")}x the command')
        ratio = None if rmse is None or not ref_rmse else rmse / ref_rmse
        stop = r.get('controller_retract') or ''
        if why:
            out[r['name']] = 'MISSED: ' + ', '.join(why)
        elif ratio is not None and ratio <= BUSY_RMSE_RATIO:
            out[r['name']] = f'ok: RMSE {ratio:.2f}x idle' + (f' (then stopped: {stop})'
                                                               if stop else '')
        elif stop:
            out[r['name']] = f'stopped: {stop} (RMSE {fmt(ratio, ".2f")}x idle)'
        else:
            out[r['name']] = f'MISSED: RMSE {fmt(ratio, ".2f")}x idle, no stop'
    return out


def fmt(v, spec='.3f'):
    """``v`` formatted with ``spec``, or '-' for None."""
    return '-' if v is None else format(v, spec)


def summary_table(runs):
    """The Markdown table of the runs (one line each)."""
    head = ('| run | feedback | offset [N] | drift [N/s] | RMSE [N] | mean err [N] | '
            'max err [N] | '
            'feedback RMSE [N] | mean depth [um] | depth std [um] | max depth [um] | RTF | '
            'late steps | watchdog trips | host steal [s] | max force [N] | held steps | '
            'retract | lifted [s] |')
    lines = [head, '|' + '---|' * 19]
    for r in runs:
        lines.append(
            f"| {r['name']} | {r['feedback']} | {r['offset_n']:g} | "
            f"{r.get('drift_n_per_s', 0.0):g} | {fmt(r['rmse_n'])} | "
            f"{fmt(r['mean_error_n'], '+.3f')} | {fmt(r['max_error_n'])} | "
            f"{fmt(r['feedback_rmse_n'])} | {fmt(r['depth_mean_um'], '.1f')} | "
            f"{fmt(r['depth_std_um'], '.1f')} | {fmt(r['depth_map_max_um'], '.1f')} | "
            f"{fmt(r.get('real_time_factor'))} | "
            f"{fmt(r.get('late_steps_fraction'), '.2%')} | "
            f"{fmt(r.get('watchdog_trips'), 'd')} | {fmt(r.get('host_steal_s'), '.2f')} | "
            f"{fmt(r.get('max_force_n'), '.2f')} | {fmt(r.get('controller_held_steps'), 'd')} "
            f"| {r.get('controller_retract') or '-'} | "
            f"{fmt(r.get('lifted_samples', 0) / 1000.0, '.2f')} |")
    return '\n'.join(lines)
