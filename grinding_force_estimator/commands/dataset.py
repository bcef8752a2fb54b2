"""``gfe dataset``: a dataset directory from a robot's own recorded bags."""

HELP = 'build a train/test dataset from recorded bags (contacts found automatically)'
DESCRIPTION = """\
gfe dataset BAG... --out DIR [--wrench-topic T] [--reference-topic T] [--labels L]
  Reads rosbag2 directories (mcap or sqlite3, as 'ros2 bag record' writes them) and bare
  .mcap files, finds every contact in each from the force level relative to the in-air
  level (no manifest, no hand-written times), and writes the dataset that 'gfe train' and
  'gfe evaluate' read: DIR/manifest.json, DIR/train/<trial>/ and DIR/test/<trial>/ (one trial
  per contact, every 5th contact by force level is a test trial) and DIR/plots/<bag>.png
  (the detected contacts over the force trace: check them at a glance).
  Labels: 'reference' (default) needs the reference topic in every bag; 'tared-sensor' labels
  with the wrist sensor itself, zero-phase low-passed, for bags recorded right after a tare
  in the air (docs/calibration.md); train and evaluate then use it by default.
  Prints per bag what it found (on stdout, once the dataset is written; progress on stderr):
  rate, gaps, contacts with their durations and force levels.
  Refuses (exit 2, nothing written) a bag at another rate than the model's, one with no
  contact, a saturated or clipped one, or one with NaN samples.
  The node reads the same wrist topic by remapping, e.g. for /netft_data:
    ros2 run grinding_force_estimator force_estimator --ros-args \\
        -r ft_sensor/wrench:=/netft_data -p model_path:=model.npz"""


def add_arguments(parser):
    from grinding_force_estimator.training import bag_dataset as D
    from grinding_force_estimator.io import topics
    parser.add_argument('bags', nargs='+', metavar='BAG', help='recorded bags')
    parser.add_argument('--out', required=True, metavar='DIR', help='dataset directory')
    parser.add_argument('--wrench-topic', default=topics.WRIST, metavar='TOPIC',
                        help='the wrist WrenchStamped topic (default %(default)s)')
    parser.add_argument('--reference-topic', default=topics.REFERENCE, metavar='TOPIC',
                        help='the reference WrenchStamped topic (default %(default)s)')
    parser.add_argument('--labels', choices=D.LABELS, default='reference',
                        help='label source recorded in the dataset (default %(default)s)')
    parser.add_argument('--model', metavar='FILE', default=None,
                        help="model whose rate and window the dataset is for (default: the "
                             "shipped one; 1 kHz, 512 samples)")
    parser.add_argument('--test-every', type=int, default=D.TEST_EVERY, metavar='K',
                        help='every K-th contact (by force level) is a test trial; 0: none '
                             '(default %(default)s)')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing dataset directory')


def run(args):
    import sys
    from grinding_force_estimator.training import bag_dataset as D
    from grinding_force_estimator.errors import ConfigError
    if args.test_every < 0:
        raise ConfigError(f'--test-every={args.test_every}: must be >= 0')
    D.build_dataset(args.bags, args.out, wrench_topic=args.wrench_topic,
                    reference_topic=args.reference_topic, labels=args.labels,
                    model_path=args.model, storage=args.storage, overwrite=args.overwrite,
                    test_every=args.test_every, report=sys.stdout)
    return 0
