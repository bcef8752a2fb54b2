"""``gfe bench sim``: offline simulator speed and full-dataset generation time.

Measures, on this machine: the closed-loop simulation speed of one trial (physics + controller,
no bag) as times real time on one core; the per-trial cost including the sensor model and the
bag write; and the time to generate the four default datasets (4 x 100 trials of 8 s) with
``--jobs`` workers, estimated from the per-trial cost (``--full`` measures it instead, a few
minutes of work).
"""

HELP = 'simulator speed (x real time) and full-dataset generation time'


def add_arguments(p):
    p.add_argument('--seconds', type=float, default=8.0,
                   help='simulated seconds per timed trial (default 8)')
    p.add_argument('--repeats', type=int, default=2, help='timed trials (default 2)')
    p.add_argument('--jobs', type=int, default=2, help='workers for the dataset estimate')
    p.add_argument('--full', action='store_true',
                   help='really generate the four default datasets into a temporary '
                        'directory (400 trials) and time it')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')


def run(args):
    import sys
    import tempfile
    import time
    from pathlib import Path

    from grinding_force_estimator.errors import ConfigError
    from grinding_force_estimator.sim import datasets
    from grinding_force_estimator.sim.scenarios import TrialSpec, run_trial
    from grinding_force_estimator.sim.sensor import SensorParams

    if args.seconds < 1.0 or args.repeats < 1 or args.jobs < 1:
        raise ConfigError(f'--seconds={args.seconds} must be >= 1, --repeats={args.repeats} '
                          f'and --jobs={args.jobs} >= 1')
    run_trial(TrialSpec(duration_s=1.0))       # warm-up (imports, MuJoCo compile)
    sim_x, trial_s = [], []
    for i in range(args.repeats):
        t0 = time.process_time()
        run_trial(TrialSpec(duration_s=args.seconds, seed=i))
        sim_x.append(args.seconds / (time.process_time() - t0))
    with tempfile.TemporaryDirectory(prefix='gfe-bench-sim-') as tmp:
        for i in range(args.repeats):
            t0 = time.perf_counter()
            datasets._run_one((f't{i}', f'train/t{i}',
                               TrialSpec(duration_s=8.0, seed=100 + i, sensor=SensorParams()),
                               tmp, args.storage))
            trial_s.append(time.perf_counter() - t0)
        per_trial = min(trial_s)
        n_trials = 4 * 5 * 20
        estimate = n_trials * per_trial / args.jobs
        full = None
        if args.full:
            t0 = time.perf_counter()
            for name in ('data1', 'data2', 'data3', 'data4'):
                datasets.simulate_dataset(name, Path(tmp) / name, jobs=args.jobs,
                                          storage=args.storage)
            full = time.perf_counter() - t0
    res = {
        'sim_x_real_time_one_core': round(max(sim_x), 2),
        'sim_x_real_time_runs': [round(x, 2) for x in sim_x],
        'trial_8s_with_sensor_and_bag_s': round(per_trial, 3),
        'datasets_trials': n_trials,
        'jobs': args.jobs,
        'datasets_estimate_s': round(estimate, 1),
        'datasets_measured_s': None if full is None else round(full, 1),
        'targets': {'sim_x_real_time': 10.0, 'datasets_s': 600.0},
    }
    total = full if full is not None else estimate
    res['ok'] = res['sim_x_real_time_one_core'] >= 10.0 and total <= 600.0
    rows = [('simulation speed, one core (physics + controller)',
             f"{res['sim_x_real_time_one_core']:.1f} x real time", '>= 10 x'),
            ('one 8 s trial incl. sensor model + bag write',
             f'{per_trial:.2f} s', ''),
            (f'4 default datasets ({n_trials} trials), --jobs {args.jobs}, estimate',
             f'{estimate / 60:.1f} min', '<= 10 min')]
    if full is not None:
        rows.append((f'4 default datasets, --jobs {args.jobs}, measured',
                     f'{full / 60:.1f} min', '<= 10 min'))
    w = max(len(r[0]) for r in rows)
    print(f"{'measurement':<{w}}  {'result':>18}  target")
    for name, val, target in rows:
        print(f'{name:<{w}}  {val:>18}  {target}')
    print('note: a shared machine; times are process CPU (speed) and wall (trial, datasets)',
          file=sys.stderr)
    return res
