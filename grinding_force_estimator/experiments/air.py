"""The in-air model: CNN+MS(LC) trained with the windows before contact and with in-air
recordings as well (:func:`air_dataset`), so that it reads ~0 N in the air. The fused estimator
wraps it, and it is the shipped ``models/cnn_ms.npz`` (the demo's model); ``cnn_ms`` stays the
paper's training. :func:`air_table` compares the two on every case.

:func:`air_dataset` runs the one simulation episode (:class:`~grinding_force_estimator.sim
.episode.Episode`) in the air.
"""

import json
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.experiments.common import rounded, simulator_key
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.experiments.paper import CASES
from grinding_force_estimator.io import atomic, topics

#: CNN+MS(LC) trained with the windows before contact and the in-air recordings as well.
AIR_MODEL = 'cnn_ms_air'
#: The step period in the in-air recordings' cache key [s]: the lag trials' (the key was made
#: for those first), kept so that caches made before stay valid. The recordings have no steps.
AIR_KEY_PERIOD_S = 2.0
#: In-air recordings: trials, duration [s], seed (distinct from the demo's 0 and 12345).
AIR_FULL = {'trials': 8, 'duration_s': 15.0, 'seed': 777}
AIR_QUICK = {'trials': 2, 'duration_s': 6.0, 'seed': 777}
#: Air-move box above the surface [m] and feed range [m/s].
AIR_BOX_XY_M, AIR_Z_RANGE_M, AIR_FEED_M_PER_S = 0.015, (0.002, 0.012), (0.002, 0.02)


def air_dataset(out_dir, trials=8, duration_s=15.0, seed=777, progress=to_stderr):
    """Simulate (or reuse) in-air recordings as a dataset at ``out_dir`` (``manifest.json`` +
    ``train/<trial>/`` bags, the simulator's layout); returns the Path.

    Each trial: per-trial randomised grinder and wrist sensor (Data1's error model), held
    still 1 s and tared, then random moves 2-12 mm above the workpiece (XY travel, lifts and
    descents, pauses) at 2-20 mm/s with the spindle running; never in contact (a touch raises
    :class:`SimulationError`). The contact phase of every trial starts after its end, so all
    its windows are "before contact" windows (``training.air_end_indices``), labelled with the
    reference force (0 N). This stands for what a user records on a real robot: its moves in
    the air with the spindle on (``docs/calibration.md``).
    """
    from grinding_force_estimator.io import bags
    from grinding_force_estimator.demo import letter
    from grinding_force_estimator.sim.episode import Episode
    from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim, randomise_params
    from grinding_force_estimator.sim.sensor import FTSensorModel, SensorParams
    out_dir = Path(out_dir)
    settings = {'kind': 'air', 'trials': trials, 'duration_s': duration_s, 'seed': seed,
                'box_xy_m': AIR_BOX_XY_M, 'z_range_m': list(AIR_Z_RANGE_M),
                'feed_m_per_s': list(AIR_FEED_M_PER_S), 'simulator': simulator_key(
                    trials, duration_s, AIR_KEY_PERIOD_S)}
    mpath = out_dir / 'manifest.json'
    if mpath.is_file():
        try:
            if json.loads(mpath.read_text()).get('settings') == settings:
                return out_dir
        except ValueError:
            pass
    t0 = time.perf_counter()
    entries = []
    n = int(round(duration_s * 1000))
    for i in range(trials):
        ss = np.random.SeedSequence([seed, i])
        s_par, s_sim, s_sen, s_path = (int(x.generate_state(1)[0]) for x in ss.spawn(4))
        rng = np.random.default_rng(s_path)
        grinder = randomise_params(GrinderParams(), np.random.default_rng(s_par))
        ep = Episode(GrindingSim(grinder, seed=s_sim, sensor=FTSensorModel(
            SensorParams(randomise=True), seed=s_sen)), tare_step=1000, in_air=True,
            what=f'air_dataset trial {i}')
        start = ep.start
        cmds = [np.repeat(start[None], 1200, axis=0)]
        here = start.copy()
        while sum(c.shape[0] for c in cmds) < n:
            target = here.copy()
            move = rng.integers(3)
            if move == 0:        # XY travel at the current height
                target[:2] = start[:2] + rng.uniform(-AIR_BOX_XY_M, AIR_BOX_XY_M, 2)
            elif move == 1:      # lift or descent
                target[2] = rng.uniform(*AIR_Z_RANGE_M)
            else:                # both
                target[:2] = start[:2] + rng.uniform(-AIR_BOX_XY_M, AIR_BOX_XY_M, 2)
                target[2] = rng.uniform(*AIR_Z_RANGE_M)
            path = letter.sample_path(here, target[None], rng.uniform(*AIR_FEED_M_PER_S))
            cmds += [path, np.repeat(target[None], int(rng.integers(0, 800)), axis=0)]
            here = target
        cmds = np.concatenate(cmds)[:n]
        stamps = np.empty(n, np.int64)
        wrist = np.empty((n, 6))
        ref = np.empty((n, 6))
        for k in range(n):
            s = ep.step(cmds[k])
            stamps[k], wrist[k], ref[k] = s.stamp_ns, s.wrist, s.reference
        name = f'air_{i:03d}'
        (out_dir / 'train').mkdir(parents=True, exist_ok=True)
        after = int(stamps[-1]) + 1
        meta = {'kind': 'air', 'dataset': 'air', 'seed': s_sim, 'z_command_mm': None,
                'contact_start_ns': None, 'contact_phase_ns': [after, after],
                'grinder': {k: v for k, v in grinder.to_dict().items()
                            if isinstance(v, (int, float))}}
        bags.write_bag(out_dir / 'train' / name, {
            topics.WRIST: bags.WrenchSeries(stamps, wrist, topics.FRAME_WRIST),
            topics.REFERENCE: bags.WrenchSeries(stamps, ref, topics.FRAME_REFERENCE)},
            metadata=meta, overwrite=True)
        entries.append({'name': name, 'path': f'train/{name}', 'split': 'train',
                        'metadata': meta})
        progress(f'[air] {i + 1}/{trials} in-air trials ({time.perf_counter() - t0:.0f} s)')
    atomic.write_text(mpath, json.dumps({'settings': settings, 'trials': entries}, indent=1))
    return out_dir


def air_table(results):
    """``[case] {'cnn_ms', AIR_MODEL}``: RMSE [N] of CNN+MS(LC) trained on contact windows (the
    paper's training) and with in-air windows as well."""
    return {case: {'cnn_ms': rounded(results[case]['cnn_ms']['overall']['rmse']),
                   AIR_MODEL: rounded(results[case][AIR_MODEL]['overall']['rmse'])}
            for case in CASES}
