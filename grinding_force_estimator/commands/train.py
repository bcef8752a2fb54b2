"""``gfe train``: train one model on the training trials of a dataset."""

HELP = 'train a model on the training trials of a dataset'
DESCRIPTION = """\
Train one model kind on the contact phase of the TRAINING trials of a dataset directory
(DIR/manifest.json + DIR/train/<trial>/ bags) and write the model file.

Windows: the 512 wrist force.z samples ending at every STRIDE-th sample (default 64) whose
stamp lies in the trial's contact phase; label: reference force.z at the window's last sample.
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
    from grinding_force_estimator import training as T
    from grinding_force_estimator.io import topics
    from grinding_force_estimator.runtime import KINDS
    parser.add_argument('--data', required=True, metavar='DIR', help='dataset directory')
    parser.add_argument('--model', required=True, choices=KINDS, help='model kind')
    parser.add_argument('--out', required=True, metavar='FILE', help='model file to write')
    parser.add_argument('--drop-low', type=int, default=None, metavar='K',
                        help='remove the K lowest mel bands (default: the kind\'s, 5 for MS)')
    parser.add_argument('--epochs', type=int, default=T.DEFAULT_EPOCHS)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--batch-size', type=int, default=T.DEFAULT_BATCH_SIZE)
    parser.add_argument('--lr', type=float, default=T.DEFAULT_LR)
    parser.add_argument('--stride', type=int, default=T.DEFAULT_TRAIN_STRIDE,
                        help='training window stride [samples] (default %(default)s)')
    parser.add_argument('--threads', type=int, default=T.DEFAULT_THREADS,
                        help='torch CPU threads (fixed for reproducibility; default 1)')
    parser.add_argument('--pad-mode', choices=('reflect', 'constant'),
                        default=T.DEFAULT_PAD_MODE, help='STFT padding of spectral models')
    parser.add_argument('--no-validation', action='store_true',
                        help='train on every training trial (no held-out validation trials)')
    parser.add_argument('--no-cache', action='store_true', help='do not use the feature cache')
    parser.add_argument('--labels', choices=T.LABELS, default=None,
                        help='label source: the reference sensor, or the wrist sensor itself, '
                             'zero-phase 5 Hz low-passed, in trials recorded right after '
                             'taring (docs/calibration.md); default: the one the dataset was '
                             'built for (gfe dataset --labels), else reference')
    parser.add_argument('--wrench-topic', default=topics.WRIST, metavar='TOPIC',
                        help='the wrist topic in the trial bags (default %(default)s)')
    parser.add_argument('--reference-topic', default=topics.REFERENCE, metavar='TOPIC',
                        help='the reference topic in the trial bags (default %(default)s; '
                             'not needed with --labels tared-sensor)')
    parser.add_argument('--air-windows', action='store_true',
                        help='also train on the windows before the contact phase (tool in the '
                             'air, touch-down, ramp; label: the reference force, ~0 N in the '
                             'air) so that the network reads ~0 N in the air (the demo\'s model)')
    parser.add_argument('--air-data', metavar='DIR', default=None,
                        help='a dataset of in-air recordings (tool moving in the air, spindle '
                             'on) whose every window is added with its reference label (~0 N); '
                             'implies --air-windows')
    parser.add_argument('--from', dest='from_model', metavar='FILE', default=None,
                        help='--model fused: wrap this trained cnn_ms model file instead of '
                             'training one')


def run(args):
    import sys
    from grinding_force_estimator import training as T
    from grinding_force_estimator.runtime import feature_config_for
    labels = args.labels or T.manifest_labels(args.data)
    # the trials are read here with the topic options (and their rate checked against the
    # model's) before any work
    trials = T.load_trials(args.data, split='train', wrench_topic=args.wrench_topic,
                           reference_topic=args.reference_topic, labels=labels,
                           sample_rate_hz=feature_config_for(args.model).sample_rate_hz)
    est, training = T.train_on_dataset(
        args.data, args.model, drop_low=args.drop_low, epochs=args.epochs, seed=args.seed,
        batch_size=args.batch_size, lr=args.lr, stride=args.stride, threads=args.threads,
        validation=not args.no_validation, cache=not args.no_cache, pad_mode=args.pad_mode,
        labels=labels, from_model=args.from_model, air_windows=args.air_windows,
        air_data=args.air_data, trials=trials)
    path = T.save_trained(est, training, args.out)
    val = training.get('val_rmse')
    train = training.get('train_rmse')
    print(f'gfe train: wrote {path} ({args.model}, {training.get("parameters", 0)} parameters, '
          f'train RMSE {"-" if train is None else f"{train:.3f} N"}, val RMSE '
          f'{"-" if val is None else f"{val:.3f} N"}, {training["wall_time_s"]:.0f} s)',
          file=sys.stderr)
    return 0
