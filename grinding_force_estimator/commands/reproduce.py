"""``gfe reproduce``: the paper's experiments end to end on simulated data."""

HELP = 'reproduce the paper: simulate, train every model, evaluate, tables and figures'
DESCRIPTION = """\
Simulate Data1..Data4 and the hysteresis test (bags cached in OUT/cache/, reused when their
settings match), train every model on the Data1 training split, evaluate cases a)-d) (test
splits of Data1..Data4), the low-band deletion ablation and the frequency-method comparison,
and write OUT/report.json, OUT/tables.md and OUT/fig_*.png. Trained models go to
OUT/cache/models/. See docs/reproduction.md for the report schema.

--quick runs the same pipeline on fewer, shorter trials and 60 epochs (a few minutes; its
numbers are a smoke test, not the paper's experiment). --ship DIR also writes the CNN+MS(LC)
models as DIR/cnn_ms.npz and DIR/fused.npz with their test metrics (the package's shipped
model is regenerated with --ship models). --ideal-check runs only the physics-or-pipeline
check (Data1/Data3 without per-trial randomisation, 300 epochs) into OUT/ideal_check.json.
"""


def add_arguments(parser):
    parser.add_argument('--out', required=True, metavar='DIR', help='output directory')
    parser.add_argument('--quick', action='store_true', help='small, fast run of the pipeline')
    parser.add_argument('--jobs', type=int, default=2, help='worker processes (default 2)')
    parser.add_argument('--ship', metavar='DIR', default=None,
                        help='also write DIR/cnn_ms.npz, DIR/fused.npz and their reports')
    parser.add_argument('--epochs', type=int, default=None, help='override the epochs')
    parser.add_argument('--only', metavar='STEP[,STEP]', default=None,
                        help='rerun only these steps into the existing OUT/report.json and '
                             'write tables.md anew (steps that need no trained models: '
                             '"calibration data", "frequency floor", "drift immunity", '
                             '"held-out levels")')
    parser.add_argument('--ideal-check', action='store_true',
                        help='only run the physics-or-pipeline check: Data1/Data3 with the '
                             'per-trial randomisation off -> OUT/ideal_check.json')


def run(args):
    from grinding_force_estimator.errors import ConfigError
    from grinding_force_estimator.experiments import ideal, runner
    if args.jobs < 1:
        raise ConfigError(f'--jobs {args.jobs}: must be >= 1')
    if args.ideal_check:
        r = ideal.ideal_physics_check(args.out, epochs=args.epochs or 300, jobs=args.jobs)
        print(f'gfe reproduce: {args.out}/ideal_check.json ({r["run_time_s"]:.0f} s)')
        return 0
    settings = {'epochs': args.epochs} if args.epochs is not None else None
    if args.only:
        steps = runner.select_steps([s.strip() for s in args.only.split(',') if s.strip()])
        report = runner.run(args.out, quick=args.quick, jobs=args.jobs, settings=settings,
                            steps=steps, merge=True)
        print(f'gfe reproduce: updated {args.out}/report.json ({", ".join(s.name for s in steps)})'
              f' and tables.md')
        return 0
    report = runner.run(args.out, quick=args.quick, jobs=args.jobs, ship=args.ship,
                        settings=settings)
    held = sum(p['holds'] for p in report['patterns'].values())
    print(f'gfe reproduce: {args.out}/report.json, tables.md; {held}/{len(report["patterns"])} '
          f'of the paper\'s patterns hold; {report["run_time_s"]:.0f} s')
    return 0
