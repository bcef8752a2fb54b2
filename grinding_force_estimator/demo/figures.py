"""The demo's figures (matplotlib Agg, PNG): forces against time, the depth maps, the depth
along the strokes. Each is written under a temporary name and renamed when complete."""


import numpy as np

from grinding_force_estimator.demo import preston
from grinding_force_estimator.demo.analysis import contact_mask, fmt
from grinding_force_estimator.demo.config import sensor_error
from grinding_force_estimator.io import atomic


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    plt.rcParams.update({'font.size': 9, 'axes.titlesize': 9, 'axes.labelsize': 9,
                         'legend.fontsize': 8, 'xtick.labelsize': 8, 'ytick.labelsize': 8})
    return plt


def _save(fig, path):
    return atomic.save_figure(fig, path, dpi=130, bbox_inches='tight')


TITLES = {'conventional': 'conventional (wrist force, 5 Hz low-pass)',
          'estimated': 'estimated'}



def error_label(spec):
    """The sensor error of a run for a title: 'offset 2 N', 'drift 0.05 N/s' or 'no error'."""
    kind = sensor_error(spec)
    if kind == 'drift':
        return f"drift {spec['drift_n_per_s']:g} N/s"
    return f"offset {spec['offset_n']:g} N" if kind == 'offset' else 'offset 0 N'

def force_figure(path, config, datas, specs):
    """Reference force, fed-back force and the command against time, one panel per run."""
    plt = _plt()
    fig, axes = plt.subplots(len(datas), 1, figsize=(10, 2.1 * len(datas)), sharex=True,
                             squeeze=False)
    pth = config.path()
    for ax, d, sp in zip(axes[:, 0], datas, specs):
        t = (d.stamps_ns - d.path_start_ns) * 1e-9
        edges = np.flatnonzero(np.diff(np.concatenate([[0], contact_mask(d, config, pth),
                                                       [0]]).astype(np.int8)))
        for i, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
            ax.axvspan(t[a], t[b - 1], color='0.92', zorder=0,
                       label='contact phase' if i == 0 else None)
        ax.plot(t, d.wrist[:, 2], color='#c6dbef', lw=0.4, label='wrist sensor (raw)')
        ax.plot(t, d.reference[:, 2], color='black', lw=0.8, label='reference sensor')
        fb = 'fed back: ' + ('wrist 5 Hz low-pass' if sp['feedback'] == 'conventional'
                             else f"estimate ({config.estimator})")
        ax.plot(t, d.feedback, color='#d62728' if sp['feedback'] == 'conventional'
                else '#1f77b4', lw=1.0, label=fb)
        ax.axhline(config.force_command_n, color='#2ca02c', ls='--', lw=0.9,
                   label='force command')
        r = sp.get('metrics', {})
        ax.set_title(f"{TITLES[sp['feedback']]}, {error_label(sp)}: contact-force "
                     f"RMSE {fmt(r.get('rmse_n'), '.2f')} N, mean error "
                     f"{fmt(r.get('mean_error_n'), '+.2f')} N", loc='left')
        ax.set_ylabel('force.z [N]')
        ax.set_ylim(-1.0, max(7.0, config.force_command_n + config.offset_n + 2.5))
        ax.grid(alpha=0.3)
        ax.legend(loc='upper right', ncol=5, fontsize=7, framealpha=0.9)
    axes[-1, 0].set_xlabel('time since the start of the path [s]')
    return _save(fig, path)


def depth_figure(path, config, dmaps, specs):
    """The depth maps side by side with ONE shared colour scale."""
    plt = _plt()
    vmax = max(float(m.depth_m.max()) for m in dmaps) * 1e6
    fig, axes = plt.subplots(1, len(dmaps), figsize=(3.0 * len(dmaps) + 1.0, 4.4),
                             squeeze=False, layout='constrained')
    im = None
    for ax, m, sp in zip(axes[0], dmaps, specs):
        x0, x1, y0, y1 = m.extent_m
        im = ax.imshow(m.depth_m * 1e6, origin='lower', extent=(x0 * 1e3, x1 * 1e3, y0 * 1e3,
                                                                 y1 * 1e3),
                       cmap='magma_r', vmin=0.0, vmax=vmax, interpolation='bilinear')
        r = sp.get('metrics', {})
        ax.set_title(f"{sp['feedback']}, {error_label(sp)}\nmean depth "
                     f"{fmt(r.get('depth_mean_um'), '.0f')} um, force RMSE "
                     f"{fmt(r.get('rmse_n'), '.2f')} N")
        ax.set_xlabel('x [mm]')
        ax.set_ylabel('y [mm]')
    cb = fig.colorbar(im, ax=axes[0].tolist(), shrink=0.85, pad=0.02)
    cb.set_label('ground depth [um] (Preston, shared scale)')
    return _save(fig, path)


def profile_figure(path, config, dmaps, specs):
    """Depth along the stroke centre lines for every run."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 3.2))
    colours = {'conventional': '#d62728', 'estimated': '#1f77b4'}
    dashes = {'clean': '-', 'offset': ':', 'drift': '--'}
    strokes = config.path().strokes
    for m, sp in zip(dmaps, specs):
        s, d = preston.stroke_profile(m, strokes)
        c, ls = colours[sp['feedback']], dashes[sensor_error(sp)]
        ax.plot(s * 1e3, d * 1e6, color=c, ls=ls, lw=1.2,
                label=f"{sp['feedback']}, {error_label(sp)}")
    base = 0.0
    for st in strokes[:-1]:
        base += float(np.linalg.norm(np.diff(st, axis=0), axis=1).sum())
        ax.axvline(base * 1e3, color='0.6', lw=0.8)
    ax.set_xlabel('arc length along the strokes (left leg | right leg | crossbar) [mm]')
    ax.set_ylabel('depth [um]')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, path)
