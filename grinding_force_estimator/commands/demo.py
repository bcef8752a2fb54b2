"""``gfe demo``: the closed-loop grinding demo (letter "A", four runs) over DDS."""

HELP = 'closed-loop grinding of the letter "A" over DDS: conventional vs estimated feedback'
DESCRIPTION = """\
Grind the letter "A" in simulation with the real ROS 2 loop at 1 kHz: fake_ft_sensor (MuJoCo
grinder in real time) -> force_estimator -> impedance_controller -> simulator, as separate
processes on a private ROS_DOMAIN_ID (localhost discovery). Four runs: force feedback from
the conventional signal (wrist force, 5 Hz low-pass) and from the estimator, each without and
with a wrist offset error (--offset, present from the start).
Writes to --out (default results/demo):
  summary.json, summary.md        per run: contact-force RMSE / mean / max error against the
                                  command (reference sensor), feedback error, Preston depth
                                  statistics, real-time factor, late steps; the targets
  forces.png                      force traces vs the reference, one panel per run
  depth_maps.png                  the four depth maps of the "A", one shared colour scale
  depth_profiles.png              depth along the strokes
  bags/<run>/ (+ <run>.npz)       rosbag2 (mcap) of each run; positions and spindle speed
  logs/                           the nodes' logs
Model: --model FILE (default: the shipped models/fused.npz, the node's default; with
--estimator ms the shipped models/cnn_ms.npz; a CNN+MS file is wrapped in the fused
estimator). --offline runs the same scenario in-process without ROS (a reference for the
physics). --busy N starts N busy loops beside every run (the loop on a busy PC), after an
idle reference run of each (<run>_idle), and judges each busy run against it (busy_runs:
max force <= 1.5x the command and RMSE <= 2x the idle run's, or a clean stop of the safety
layer with its reason); --only and --repeat pick and repeat runs (e.g. --busy 2 --only
estimated_no_offset --repeat 5). Progress
on stderr; the table and the paths of the pictures on stdout. See docs/demo.md."""


def add_arguments(p):
    p.add_argument('--out', default='results/demo', metavar='DIR',
                   help='output directory (default results/demo)')
    p.add_argument('--model', default=None, metavar='FILE',
                   help='fused or CNN+MS model file (default: the shipped models/fused.npz; '
                   'models/cnn_ms.npz with --estimator ms)')
    p.add_argument('--estimator', choices=('fused', 'ms'), default='fused',
                   help='estimated feedback: fused (low-pass minus a bias learned from the MS '
                        'estimate, default) or ms (the CNN+MS estimate itself)')
    p.add_argument('--offset', type=float, default=2.0, metavar='N',
                   help='wrist offset error of the offset runs [N] (default 2)')
    p.add_argument('--drift', type=float, default=0.0, metavar='N_PER_S',
                   help='also run with a linear wrist drift of this rate [N/s] from the start '
                        '(default 0: no drift runs)')
    p.add_argument('--force-command', type=float, default=3.0, metavar='N',
                   help='constant force command [N] (default 3)')
    p.add_argument('--height', type=float, default=30.0, metavar='MM',
                   help='letter height [mm] (default 30)')
    p.add_argument('--width', type=float, default=20.0, metavar='MM',
                   help='letter width [mm] (default 20)')
    p.add_argument('--feed', type=float, default=5.0, metavar='MM_PER_S',
                   help='feed along the path [mm/s] (default 5)')
    p.add_argument('--strokes', type=int, default=3, choices=(1, 2, 3),
                   help='strokes of the "A" to grind (default 3: both legs and the crossbar)')
    p.add_argument('--seed', type=int, default=0, help='simulator/sensor seed (default 0)')
    p.add_argument('--offline', action='store_true',
                   help='run the scenario in-process without ROS (reference loop)')
    p.add_argument('--lockstep', action='store_true',
                   help='the simulator waits for the command of each state: stable on an '
                        'overloaded host, but NOT real time (the summary says so)')
    p.add_argument('--no-bags', action='store_true', help='do not write the run bags')
    p.add_argument('--busy', type=int, default=0, metavar='N',
                   help='start N busy-loop processes (yes > /dev/null) beside every run: the '
                        'loop on a busy PC (default 0)')
    p.add_argument('--only', default=None, metavar='RUN[,RUN]',
                   help='only these runs (conventional_no_offset, estimated_no_offset, '
                        'conventional_offset_<N>N, estimated_offset_<N>N)')
    p.add_argument('--repeat', type=int, default=1, metavar='K',
                   help='run each selected run K times in a row (default 1)')


def run(args):
    import sys
    import time

    from grinding_force_estimator.demo.analysis import summary_table
    from grinding_force_estimator.errors import ConfigError
    from grinding_force_estimator.demo.config import DemoConfig, select_runs
    from grinding_force_estimator.demo.offline import OfflineRunner
    from grinding_force_estimator.demo.session import run_demo

    t0 = time.monotonic()
    cfg = DemoConfig(height_m=args.height * 1e-3, width_m=args.width * 1e-3,
                     feed_m_per_s=args.feed * 1e-3, force_command_n=args.force_command,
                     offset_n=args.offset, drift_n_per_s=args.drift, strokes=args.strokes,
                     estimator=args.estimator, seed=args.seed, lockstep=args.lockstep)
    only = args.only.split(',') if args.only is not None else None
    if args.offline and args.busy:
        raise ConfigError('--busy needs the loop over DDS, not --offline')
    runs = select_runs(cfg, only, args.repeat, args.busy)
    if args.offline:
        runner = OfflineRunner()
    else:
        from grinding_force_estimator.nodes.demo_run import RosRunner
        runner = RosRunner(busy=args.busy)
    doc = run_demo(args.out, cfg, model_path=args.model, runner=runner, bags=not args.no_bags,
                   runs=runs)
    print(summary_table(doc['runs']))
    print()
    for k, t in doc['targets'].items():
        ok = {True: 'ok', False: 'MISSED', None: 'info'}[t['ok']]
        v = '-' if t['value'] is None else f"{t['value']:.3f}"
        print(f"{k}: {v} (target {t['limit']}) {ok}")
        for name, verdict in t.get('runs', {}).items():
            print(f'  {name}: {verdict}')
    print()
    print(f"summary: {doc['paths']['summary_json']}, {doc['paths']['summary_md']}")
    for f in doc['paths']['figures']:
        print(f'figure:  {f}')
    print(f'gfe demo: done in {time.monotonic() - t0:.0f} s', file=sys.stderr)
    return 0
