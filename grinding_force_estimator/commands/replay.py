"""``gfe replay``: run the estimator over a bag offline, or publish a bag over ROS."""

HELP = 'estimate a bag offline (--out) or publish it over ROS (--publish)'
DESCRIPTION = """\
Offline (fast path):  gfe replay BAG --out OUTBAG [--model FILE] [--storage mcap|sqlite3]
  Reads /ft_sensor/wrench (and every other WrenchStamped topic) from BAG - a rosbag2
  directory (mcap or sqlite3) or a bare .mcap file - computes the force_estimator node's output
  (same model code, input policy, self-diagnosis/fallback and warm-up as the node's defaults) and
  writes OUTBAG with the input topics plus /ft_sensor/wrench_filtered. OUTBAG ending in .mcap is
  written as a bare mcap file, otherwise as a rosbag2 directory. Nothing is left at OUTBAG on
  error.
Publish:  gfe replay BAG --publish [--rate 1.0]
  Publishes the bag's WrenchStamped topics (reliable) at the recorded pace times --rate, as
  'ros2 bag play' would; start the force_estimator node to get /ft_sensor/wrench_filtered."""


def add_arguments(parser):
    parser.add_argument('bag', metavar='BAG', help='rosbag2 directory or .mcap file')
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument('--out', metavar='OUTBAG', help='write the estimated bag here')
    mode.add_argument('--publish', action='store_true', help='publish over ROS instead')
    parser.add_argument('--model', metavar='FILE', default=None,
                        help='model file (default: the shipped models/cnn_ms.pt)')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap',
                        help='storage of a rosbag2 OUTBAG (default mcap)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing OUTBAG')
    parser.add_argument('--warmup', choices=('lowpass', 'none'), default='lowpass',
                        help="as the node's warmup parameter (default lowpass)")
    parser.add_argument('--passthrough', choices=('raw', 'lowpass'), default='raw',
                        help="as the node's passthrough parameter (default raw)")
    parser.add_argument('--decimation', type=int, default=1,
                        help="as the node's decimation parameter (default 1)")
    parser.add_argument('--max-gap', type=float, default=0.05, metavar='S',
                        help="as the node's max_gap parameter [s] (default 0.05)")
    parser.add_argument('--invalid-output', choices=('fallback', 'estimate', 'none'),
                        default='fallback', help="as the node's invalid_output parameter "
                        '(default fallback)')
    parser.add_argument('--saturation', type=float, default=1000.0, metavar='N',
                        help="as the node's saturation_n parameter [N] (default 1000)")
    parser.add_argument('--rate', type=float, default=1.0,
                        help='--publish: speed factor over the recorded pace (default 1.0)')
    parser.add_argument('--wait', type=float, default=2.0, metavar='S',
                        help='--publish: wait up to S seconds for subscribers (default 2)')


def run(args):
    import sys
    from grinding_force_estimator import replay
    if args.publish:
        replay.publish_bag(args.bag, rate=args.rate, wait_subscribers=args.wait)
        return 0
    summary = replay.replay_offline(
        args.bag, args.out, model_path=args.model, storage=args.storage,
        overwrite=args.overwrite, warmup=args.warmup, passthrough=args.passthrough,
        decimation=args.decimation, max_gap_s=args.max_gap,
        invalid_output=args.invalid_output, saturation_n=args.saturation)
    print(f"{summary['bag']} -> {summary['out']}: model {summary['model']}, "
          f"{summary['samples']} samples, {summary['estimates']} outputs, "
          f"{summary['dropped']} without output (warm-up none/decimation/dropped); topics "
          f"{', '.join(summary['topics'])}", file=sys.stderr)
    return 0
