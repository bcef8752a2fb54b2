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
"""


def add_arguments(parser):
    from grinding_force_estimator.models import KINDS
    from grinding_force_estimator import training as T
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


def run(args):
    import sys
    from grinding_force_estimator import training as T
    est, training = T.train_on_dataset(
        args.data, args.model, drop_low=args.drop_low, epochs=args.epochs, seed=args.seed,
        batch_size=args.batch_size, lr=args.lr, stride=args.stride, threads=args.threads,
        validation=not args.no_validation, cache=not args.no_cache, pad_mode=args.pad_mode)
    path = T.save_trained(est, training, args.out)
    val = training.get('val_rmse')
    train = training.get('train_rmse')
    print(f'gfe train: wrote {path} ({args.model}, {training["parameters"]} parameters, '
          f'train RMSE {"-" if train is None else f"{train:.3f} N"}, val RMSE '
          f'{"-" if val is None else f"{val:.3f} N"}, {training["wall_time_s"]:.0f} s)',
          file=sys.stderr)
    return 0
