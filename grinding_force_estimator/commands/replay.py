"""``gfe replay``: run the estimator over a bag offline, or publish a bag over ROS."""

HELP = 'estimate a bag offline (--out) or publish it over ROS (--publish)'
DESCRIPTION = """\
Offline:  gfe replay BAG --out OUTBAG [--model FILE] [--storage mcap|sqlite3]
  Reads the wrist wrench topic (--wrench-topic, default /ft_sensor/wrench) and every other
  WrenchStamped topic from BAG - a rosbag2 directory (mcap or sqlite3) or a bare .mcap file -
  computes the force_estimator node's output (same model code, input policy, self-diagnosis,
  fallback and warm-up as the node; the options below are the node's parameters of the same
  names) and writes OUTBAG with the input topics plus the filtered wrench (--output-topic,
  default /ft_sensor/wrench_filtered). OUTBAG ending in .mcap is written as a bare mcap file,
  otherwise as a rosbag2 directory. Nothing is left at OUTBAG on error.
Publish:  gfe replay BAG --publish [--rate 1.0]
  Publishes the bag's WrenchStamped topics (reliable) at the recorded pace times --rate, as
  'ros2 bag play' would; start the force_estimator node to get the filtered wrench."""


def add_arguments(parser):
    from grinding_force_estimator import settings
    from grinding_force_estimator.io import topics
    from grinding_force_estimator.pipeline import PipelineConfig
    parser.add_argument('bag', metavar='BAG', help='rosbag2 directory or .mcap file')
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument('--out', metavar='OUTBAG', help='write the estimated bag here')
    mode.add_argument('--publish', action='store_true', help='publish over ROS instead')
    parser.add_argument('--model', metavar='FILE', default=None,
                        help='model file (default: the shipped fused estimator)')
    parser.add_argument('--wrench-topic', default=topics.WRIST, metavar='TOPIC',
                        help='the wrist WrenchStamped topic (default %(default)s)')
    parser.add_argument('--output-topic', default=topics.FILTERED, metavar='TOPIC',
                        help='the estimate topic written to OUTBAG (default %(default)s)')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                        help='storage of a rosbag2 OUTBAG (default mcap)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing OUTBAG')
    settings.add_options(parser, PipelineConfig)
    parser.add_argument('--rate', type=float, default=1.0,
                        help='--publish: speed factor over the recorded pace (default 1.0)')
    parser.add_argument('--wait', type=float, default=2.0, metavar='S',
                        help='--publish: wait up to S seconds for subscribers (default 2)')


def run(args):
    import sys
    from grinding_force_estimator import replay, settings
    from grinding_force_estimator.pipeline import PipelineConfig
    if args.publish:
        from grinding_force_estimator.nodes.bag_player import publish_bag
        publish_bag(args.bag, rate=args.rate, wait_subscribers=args.wait)
        return 0
    config = settings.options_of(args, PipelineConfig)
    summary = replay.replay_offline(
        args.bag, args.out, model_path=args.model, storage=args.storage,
        overwrite=args.overwrite, config=config, wrench_topic=args.wrench_topic,
        output_topic=args.output_topic)
    reasons = ', '.join(f'{k} {v}' for k, v in summary['reasons'].items() if v and k != 'ok')
    print(f"{summary['bag']} -> {summary['out']}: model {summary['model']}, "
          f"{summary['samples']} samples, {summary['outputs']} outputs: {summary['estimates']} "
          f"estimates, {summary['outputs'] - summary['estimates']} fallback or warm-up"
          f"{f' ({reasons})' if reasons else ''}; {summary['dropped']} without output; topics "
          f"{', '.join(summary['topics'])}", file=sys.stderr)
    return 0
