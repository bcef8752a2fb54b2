"""``gfe simulate``: write one of the paper's datasets as rosbag2 directories."""

HELP = 'simulate a dataset (data1..data4, hysteresis, continuous) as rosbag2 bags'
DESCRIPTION = """\
Simulate the MuJoCo grinder under impedance control and write a dataset:
  DIR/manifest.json               settings + one entry per trial (path, split, metadata)
  DIR/{train,test}/<trial>/       one rosbag2 directory per trial: /ft_sensor/wrench,
                                  /worktable/wrench, /trial/metadata
  DIR/hysteresis.json             (--dataset hysteresis) residual per push, mean, variance
Datasets: data1 plain; data2 +OFFSET N added in software to the wrist force.z; data3 the
offset from a weight present at tare time; data4 XY motion after contact; hysteresis nine
alternating ~100 N pushes per trial (trials = TRAIN+TEST, all in test/); continuous the
recommended calibration recording (docs/calibration.md): --train-trials trials, each one
random force level over 0.4-7.5 N held 7.4 s, and --test-per-level trials at each of 13 test
levels from 0.5 to 6.5 N (--trials-per-command, --duration, --z-commands, --xy and
--force-command apply to data1..data4 and hysteresis only).
z commands are relative to the contact point, z up: +1 mm is above the contact point and
gives 1.5 N less force (F = F_cmd - 1.5 N/mm * z). Negative lists need '=':
  gfe simulate --dataset data1 --out /tmp/d1 --z-commands=-2,0,2 --trials-per-command 3:1
An existing dataset with identical settings is reused (use --force to regenerate).
Progress goes to stderr; the output location to stdout. See docs/simulator.md."""


def _floats(text):
    import argparse
    try:
        return [float(v) for v in text.split(',') if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected comma-separated numbers, got {text!r}')


def _split(text):
    import argparse
    try:
        if ':' in text:
            a, b = text.split(':')
            return int(a), int(b)
        n = int(text)
        return n, max(1, n // 3)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected TRAIN:TEST or N, got {text!r}')


def add_arguments(p):
    p.add_argument('--dataset', required=True,
                   choices=('data1', 'data2', 'data3', 'data4', 'hysteresis', 'continuous'))
    p.add_argument('--train-trials', type=int, default=None, metavar='N',
                   help='continuous: training trials (default 80)')
    p.add_argument('--test-per-level', type=int, default=None, metavar='N',
                   help='continuous: test trials per test level (default 2)')
    p.add_argument('--out', required=True, metavar='DIR', help='output dataset directory')
    p.add_argument('--trials-per-command', type=_split, default=(15, 5), metavar='TRAIN:TEST',
                   help='trials per z command, train:test (default 15:5; a single N means '
                        'N:max(1, N//3)); hysteresis: TRAIN+TEST trials')
    p.add_argument('--duration', type=float, default=8.0, metavar='S',
                   help='seconds per trial (default 8; hysteresis trials have a fixed length)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--offset', type=float, default=None, metavar='N',
                   help='wrist offset [N] for data2/data3 (default 2.0)')
    p.add_argument('--drift-rate', type=float, default=0.0, metavar='N_PER_S',
                   help='slow linear ramp on the wrist force.z [N/s] (default 0)')
    p.add_argument('--xy', type=_floats, default=None, metavar='X,Y',
                   help='XY motion after contact [m] (data4 default 0.02,-0.03)')
    p.add_argument('--z-commands', type=_floats, default=None, metavar='MM,...',
                   help='z commands relative to the contact point [mm], z up '
                        '(default -2,-1,0,1,2)')
    p.add_argument('--force-command', type=float, default=None, metavar='N',
                   help='force command [N] (default 3.5)')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    p.add_argument('--jobs', type=int, default=1, help='worker processes (default 1)')
    p.add_argument('--no-randomise', action='store_true',
                   help='switch off the per-trial randomisation (grinder and sensor draws)')
    p.add_argument('--control-force', choices=('true', 'wrist'), default='true',
                   help="force the controller feeds back: the true contact force ('true', "
                        "default) or the measured wrist force")
    p.add_argument('--mu-range', type=_floats, default=None, metavar='LOW,HIGH',
                   help='per-trial friction coefficient range (default 0.42,0.50: one stone on '
                        'one material; 0.3,0.6 spans stones and materials)')
    p.add_argument('--force', action='store_true', help='regenerate even if cached')


def run(args):
    import json
    import sys
    from pathlib import Path

    from grinding_force_estimator.sim import datasets

    from grinding_force_estimator.errors import ConfigError

    common = {'seed': args.seed, 'offset_n': args.offset, 'drift_rate_n_per_s': args.drift_rate,
              'storage': args.storage, 'randomise': not args.no_randomise,
              'control_force': args.control_force, 'mu_range': args.mu_range}
    if args.dataset == 'continuous':
        settings = dict(datasets.CALIBRATION_SETTINGS, **common)
        for key, value in (('train_trials', args.train_trials),
                           ('test_per_level', args.test_per_level)):
            if value is not None:
                settings[key] = value
    else:
        if args.train_trials is not None or args.test_per_level is not None:
            raise ConfigError('--train-trials and --test-per-level apply to --dataset '
                              f'continuous, not {args.dataset!r} (use --trials-per-command)')
        settings = dict(common, train_per_command=args.trials_per_command[0],
                        test_per_command=args.trials_per_command[1], duration_s=args.duration,
                        xy_m=args.xy, z_commands_mm=args.z_commands,
                        force_command_n=args.force_command)
    resolved = datasets.resolve_settings(args.dataset, **settings)
    out = Path(args.out)
    if not args.force and datasets.is_cached(out, resolved):
        print(f'{out}: dataset {args.dataset} with these settings exists; reused '
              '(--force regenerates)', file=sys.stderr)
    else:
        n = len(datasets.trial_plan(resolved))
        print(f'simulating {args.dataset}: {n} trials, '
              f'{args.jobs} job(s) -> {out}', file=sys.stderr)
    out = datasets.simulate_dataset(args.dataset, out, jobs=args.jobs, reuse=not args.force,
                                    **settings)
    man = datasets.load_manifest(out)
    splits = {}
    for t in man['trials']:
        splits[t['split']] = splits.get(t['split'], 0) + 1
    parts = ', '.join(f'{k} {v}' for k, v in sorted(splits.items()))
    print(f'wrote {out / datasets.MANIFEST} ({parts} trial bags under {out})')
    if args.dataset == 'hysteresis':
        with open(out / 'hysteresis.json') as f:
            h = json.load(f)
        print(f"wrote {out / 'hysteresis.json'}: residual mean {h['mean_n']:.2f} N, variance "
              f"{h['variance_n2']:.2f} N^2 over {len(h['residuals_n'])} x {h['pushes']} pushes "
              f"(paper: 4.31 N, 1.54 N^2)")
    return 0
