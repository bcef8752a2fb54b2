"""``gfe replay``: run the estimator over a bag offline, or publish a bag over ROS."""

HELP = 'estimate a bag offline (--out) or publish it over ROS (--publish)'
DESCRIPTION = """\
Offline:  gfe replay BAG --out OUTBAG [--model FILE] [--storage mcap|sqlite3]
  Reads the wrist wrench topic (--wrench-topic, default /ft_sensor/wrench) and every other
  topic from BAG - a rosbag2 directory (mcap or sqlite3) or a bare .mcap file - computes the
  force_estimator node's output (same model code, input policy, self-diagnosis, fallback and
  warm-up as the node; the options below are the node's parameters of the same names) and
  writes OUTBAG with the input topics plus the filtered wrench (--output-topic, default
  /ft_sensor/wrench_filtered). OUTBAG ending in .mcap is written as a bare mcap file,
  otherwise as a rosbag2 directory. The bag is read and written a chunk at a time (any
  length, bounded memory; a progress bar on stderr for long bags). Nothing is left at OUTBAG
  on error.
  The input rate is checked first: a stream that is not at the model's rate (e.g. a 100 Hz
  sensor for a 1 kHz model) is refused, because every output would be the low-pass fallback;
  --allow-rate-mismatch writes that fallback anyway. The summary (on stdout; progress and
  warnings on stderr) counts the outputs that are the model's estimate and those that are the
  fallback, with the reasons, and with a reference topic gives the RMSE of each apart.
  The node reads the same topic by remapping its input, e.g. for a sensor on /netft_data:
    ros2 run grinding_force_estimator force_estimator --ros-args \\
        -r ft_sensor/wrench:=/netft_data -p model_path:=model.npz
Publish:  gfe replay BAG --publish [--rate 1.0]
  Publishes the bag's WrenchStamped topics (reliable) at the recorded pace times --rate, as
  'ros2 bag play' would; start the force_estimator node to get the filtered wrench."""


def add_arguments(parser):
    from grinding_force_estimator import settings
    from grinding_force_estimator.io import topics
    from grinding_force_estimator.estimator.pipeline import PipelineConfig
    from grinding_force_estimator.evaluation.replay import DEFAULT_WORKERS
    parser.add_argument('bag', metavar='BAG', help='rosbag2 directory or .mcap file')
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument('--out', metavar='OUTBAG', help='write the estimated bag here')
    mode.add_argument('--publish', action='store_true', help='publish over ROS instead')
    parser.add_argument('--model', metavar='FILE', default=None,
                        help='model file (default: the shipped fused estimator)')
    parser.add_argument('--wrench-topic', default=topics.WRIST, metavar='TOPIC',
                        help='the wrist WrenchStamped topic (default %(default)s; the node: '
                             f'-r {topics.relative(topics.WRIST)}:=TOPIC)')
    parser.add_argument('--reference-topic', default=topics.REFERENCE, metavar='TOPIC',
                        help='a reference WrenchStamped topic: when the bag has it, the '
                             'summary gives the RMSE of the output against it (default '
                             '%(default)s)')
    parser.add_argument('--output-topic', default=topics.FILTERED, metavar='TOPIC',
                        help='the estimate topic written to OUTBAG (default %(default)s)')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                        help='storage of a rosbag2 OUTBAG (default mcap)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing OUTBAG')
    parser.add_argument('--allow-rate-mismatch', action='store_true',
                        help="write the low-pass fallback for a stream that is not at the "
                             "model's rate instead of refusing it")
    parser.add_argument('--workers', type=int, choices=(1, 2), default=DEFAULT_WORKERS,
                        help='processes for the features and the network: 2 starts a second '
                             'one for bags of 30 s or more (default %(default)s)')
    parser.add_argument('--progress', choices=('auto', 'on', 'off'), default='auto',
                        help='progress bar on stderr (auto: for bags of a minute or more)')
    settings.add_options(parser, PipelineConfig)
    parser.add_argument('--rate', type=float, default=1.0,
                        help='--publish: speed factor over the recorded pace (default 1.0)')
    parser.add_argument('--wait', type=float, default=2.0, metavar='S',
                        help='--publish: wait up to S seconds for subscribers (default 2)')


def run(args):
    import sys
    from grinding_force_estimator import settings
    from grinding_force_estimator.evaluation import replay
    from grinding_force_estimator.estimator.pipeline import PipelineConfig
    if args.publish:
        from grinding_force_estimator.nodes.bag_player import publish_bag
        publish_bag(args.bag, rate=args.rate, wait_subscribers=args.wait)
        return 0
    config = settings.options_of(args, PipelineConfig)
    summary = replay.replay_offline(
        args.bag, args.out, model_path=args.model, storage=args.storage,
        overwrite=args.overwrite, config=config, wrench_topic=args.wrench_topic,
        output_topic=args.output_topic, reference_topic=args.reference_topic,
        allow_rate_mismatch=args.allow_rate_mismatch,
        workers=args.workers, progress={'auto': None, 'on': True, 'off': False}[args.progress])
    for line in replay.summary_warnings(summary):
        print(line, file=sys.stderr)
    print(replay.summary_text(summary))       # the result on stdout, warnings on stderr
    return 0
