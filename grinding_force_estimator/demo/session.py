"""The whole demo: every run through a runner, the analysis, the figures, the bags and the
summary (pure; no rclpy).

A runner has ``mode`` ('offline' | 'ros'), ``run(config, spec, model_file, out_dir, progress)
-> RunData``, ``label(config)`` (the summary's ``mode``) and ``notes(config)`` (notes the
summary leads with): :class:`grinding_force_estimator.demo.offline.OfflineRunner` in this
process, :class:`grinding_force_estimator.nodes.demo_run.RosRunner` over DDS.
"""

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.demo.analysis import analyse, check_targets, fmt
from grinding_force_estimator.demo.config import DemoConfig, runs_for
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.demo.figures import depth_figure, force_figure, profile_figure
from grinding_force_estimator.demo.model import prepare_model
from grinding_force_estimator.demo.offline import OfflineRunner
from grinding_force_estimator.demo.report import notes as base_notes
from grinding_force_estimator.demo.report import write_gitignore, write_run_bag, write_summary


def run_demo(out_dir='results/demo', config=DemoConfig(), model_path=None, runner=None,
             bags=True, progress=to_stderr, runs=None):
    """Run the four runs (or ``runs``), analyse, write figures, bags and the summary.

    ``runner``: how each run is made (module docstring); default :class:`OfflineRunner` (the
    in-process reference loop); ``gfe demo`` passes the nodes over DDS
    (:class:`grinding_force_estimator.nodes.demo_run.RosRunner`). Returns the summary dict
    (also written to ``out_dir/summary.json``).
    """
    runner = runner if runner is not None else OfflineRunner()
    mode = runner.mode
    t0 = time.monotonic()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix='gfe_demo_'))
    try:
        model_file, est, model_info = prepare_model(config, model_path, work)
        progress(f'gfe demo: model {model_info["model_path"]} as the {model_info["estimator"]} '
                 f'estimator; mode {mode}; results in {out}')
        specs = runs if runs is not None else runs_for(config)
        pth = config.path()
        progress(f'gfe demo: letter A {config.height_m * 1e3:g} x {config.width_m * 1e3:g} mm, '
                 f'{config.strokes} stroke(s), {pth.grind_length_m() * 1e3:.0f} mm ground of '
                 f'{pth.length_m() * 1e3:.0f} mm path, {pth.length_m() / config.feed_m_per_s:.1f}'
                 f' s per run at {config.feed_m_per_s * 1e3:g} mm/s; {len(specs)} runs')
        xs = np.concatenate([s[:, 0] for s in pth.strokes])
        ys = np.concatenate([s[:, 1] for s in pth.strokes])
        extent = (xs.min(), xs.max(), ys.min(), ys.max())
        datas, dmaps, results = [], [], []
        for i, sp in enumerate(specs):
            progress(f'gfe demo: run {i + 1}/{len(specs)} {sp["name"]}: {sp["feedback"]} '
                     f'feedback, offset {sp["offset_n"]:g} N, drift '
                     f'{sp.get("drift_n_per_s", 0.0):g} N/s (load average '
                     f'{os.getloadavg()[0]:.2f})')
            load0 = os.getloadavg()[0]
            data = runner.run(config, sp, model_file, out, progress)
            metrics, dmap = analyse(data, config, extent)
            res = {'name': sp['name'], 'feedback': sp['feedback'], 'offset_n': sp['offset_n'],
                   'drift_n_per_s': sp.get('drift_n_per_s', 0.0)}
            res.update(metrics)
            res['load_average_1min'] = [load0, os.getloadavg()[0]]     # at start, at end
            sp = dict(sp, metrics=metrics)
            specs[i] = sp
            if bags:
                bag = write_run_bag(out / 'bags' / sp['name'], data,
                                    {'demo': config.to_dict(), 'run': res,
                                     'model': model_info})
                res['bag'] = str(Path(bag).relative_to(out))
            results.append(res)
            datas.append(data)
            dmaps.append(dmap)
            progress(f'gfe demo:   {sp["name"]}: contact-force RMSE {fmt(res["rmse_n"])} N '
                     f'(mean {fmt(res["mean_error_n"], "+.3f")} N), feedback RMSE '
                     f'{fmt(res["feedback_rmse_n"])} N, mean depth '
                     f'{fmt(res["depth_mean_um"], ".1f")} um, RTF '
                     f'{fmt(res.get("real_time_factor"))}, late steps '
                     f'{fmt(res.get("late_steps_fraction"), ".2%")}, host steal '
                     f'{fmt(res.get("host_steal_s"), ".2f")} s, watchdog trips '
                     f'{res.get("watchdog_trips")}')
        figures = [force_figure(out / 'forces.png', config, datas, specs),
                   depth_figure(out / 'depth_maps.png', config, dmaps, specs),
                   profile_figure(out / 'depth_profiles.png', config, dmaps, specs)]
        targets = check_targets(results, config)
        notes = runner.notes(config) + base_notes(config)
        load = os.getloadavg()
        notes.append(f'host: {os.cpu_count()} cores, load average at the end '
                     f'{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1 / 5 / 15 min)')
        extra = {'mode': runner.label(config),
                 'load_average_end': list(load), 'model': model_info,
                 'wall_time_s': time.monotonic() - t0,
                 'notes': notes}
        js, md = write_summary(out, config, results, targets, figures, extra)
        write_gitignore(out)
        doc = json.loads(js.read_text())
        doc['paths'] = {'summary_json': str(js), 'summary_md': str(md),
                        'figures': [str(out / f) for f in figures]}
        return doc
    finally:
        shutil.rmtree(work, ignore_errors=True)
