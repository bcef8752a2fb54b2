"""``gfe train``: train one model on the training trials of a dataset."""

HELP = 'train a model on the training trials of a dataset'
DESCRIPTION = """\
Train one model kind on the contact phase of the TRAINING trials of a dataset directory
(DIR/manifest.json + DIR/train/<trial>/ bags) and write the model file.

Windows: the 512 wrist force.z samples ending at every STRIDE-th sample (default 64) whose
stamp lies in the trial's contact phase; label: reference force.z at the window's last sample.
--recipe law (the shipped models) trains 300 epochs with the spectral shift (--shift-bands 3),
so that the network reads the frequency-force law instead of recognising the training levels
(docs/calibration.md).
Inputs and labels are normalised from the training windows only. One trial per z command is
held out for the validation metrics (when a command has >= 5 trials). Adam, lr 1e-3, MSE,
1000 epochs by default (the paper's). Features are cached in DIR/.gfe_cache/.
The same seed gives the same model. Progress goes to stderr.

'lpf' (the 5 Hz first-order low-pass baseline) needs no training; its file is written for
uniformity. Spectral models use reflection padding (see docs/reproduction.md).
'fused' trains the CNN+MS network exactly as cnn_ms (or wraps --from FILE) and adds the bias
observer (low-passed wrist force minus a bias learned from the MS estimate).
--labels tared-sensor trains without a reference sensor (see docs/calibration.md); a dataset
from 'gfe dataset --labels tared-sensor' uses it by default. --wrench-topic/--reference-topic
name the topics in the trial bags (gfe dataset writes the defaults).
--air-windows adds the windows before the contact phase (label: the reference force, about
0 N in the air): the shipped models/cnn_ms.npz is trained so (docs/reproduction.md).
"""


def add_arguments(parser):
    from grinding_force_estimator import settings
    from grinding_force_estimator.io import topics
    from grinding_force_estimator.estimator.runtime import KINDS
    from grinding_force_estimator.training.trainer import TrainConfig
    parser.add_argument('--data', required=True, metavar='DIR', help='dataset directory')
    parser.add_argument('--model', required=True, choices=KINDS, help='model kind')
    parser.add_argument('--out', required=True, metavar='FILE', help='model file to write')
    parser.add_argument('--recipe', choices=('paper', 'law'), default='paper',
                        help="defaults of the options below: paper = the paper's training "
                             "(1000 epochs), law = the shipped models' (300 epochs with the "
                             'spectral shift: reads the frequency-force law, '
                             'docs/calibration.md); default paper')
    settings.add_options(parser, TrainConfig)
    parser.add_argument('--no-cache', action='store_true', help='do not use the feature cache')
    parser.add_argument('--wrench-topic', default=topics.WRIST, metavar='TOPIC',
                        help='the wrist topic in the trial bags (default %(default)s)')
    parser.add_argument('--reference-topic', default=topics.REFERENCE, metavar='TOPIC',
                        help='the reference topic in the trial bags (default %(default)s; '
                             'not needed with --labels tared-sensor)')
    parser.add_argument('--air-data', metavar='DIR', default=None,
                        help='a dataset of in-air recordings (tool moving in the air, spindle '
                             'on) whose every window is added with its reference label (~0 N); '
                             'implies --air-windows')
    parser.add_argument('--from', dest='from_model', metavar='FILE', default=None,
                        help='--model fused: wrap this trained cnn_ms model file instead of '
                             'training one')


def run(args):
    import sys
    from grinding_force_estimator import settings
    from grinding_force_estimator.training.dataset import load_trials, manifest_labels
    from grinding_force_estimator.estimator.runtime import feature_config_for
    from grinding_force_estimator.training.trainer import LAW, PAPER, TrainConfig, save_trained, \
        train_on_dataset
    chosen = settings.given_options(args, TrainConfig)
    if 'labels' not in chosen:      # the label source the dataset was built for
        chosen['labels'] = manifest_labels(args.data)
    config = (LAW if args.recipe == 'law' else PAPER).replace(**chosen)
    # the trials are read here with the topic options (and their rate checked against the
    # model's) before any work
    trials = load_trials(args.data, split='train', wrench_topic=args.wrench_topic,
                         reference_topic=args.reference_topic, labels=config.labels,
                         sample_rate_hz=feature_config_for(args.model).sample_rate_hz)
    est, training = train_on_dataset(args.data, args.model, config, trials=trials,
                                     cache=not args.no_cache, from_model=args.from_model,
                                     air_data=args.air_data)
    path = save_trained(est, training, args.out)
    val = training.get('val_rmse')
    train = training.get('train_rmse')
    print(f'gfe train: wrote {path} ({args.model}, {training.get("parameters", 0)} parameters, '
          f'train RMSE {"-" if train is None else f"{train:.3f} N"}, val RMSE '
          f'{"-" if val is None else f"{val:.3f} N"}, {training["wall_time_s"]:.0f} s)',
          file=sys.stderr)
    return 0
