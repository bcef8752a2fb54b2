"""``gfe evaluate``: score a model file on the test trials of a dataset."""

HELP = 'RMSE / MAE / max error of a model on the test trials of a dataset'
DESCRIPTION = """\
Evaluate a model file against the labels (the reference force.z, or the tared wrist sensor for
a dataset built with 'gfe dataset --labels tared-sensor') over the contact phase of the TEST
trials of a dataset directory: RMSE, MAE and maximum absolute error [N], per trial and overall
(all samples pooled), and RMSE and mean bias per force level (the trials' commanded level; a
model that recognises its training levels shows biases between them). Samples: every
STRIDE-th window end (default 1: every sample) in the contact phase, the same for every
model. The trials' rate is checked against the model's first. Prints a summary on stdout
(notes on stderr); --json writes everything.
"""


def add_arguments(parser):
    from grinding_force_estimator.evaluation import evaluate as E
    from grinding_force_estimator.training.dataset import LABELS
    from grinding_force_estimator.io import topics
    parser.add_argument('--model', required=True, metavar='FILE', help='model file')
    parser.add_argument('--data', required=True, metavar='DIR', help='dataset directory')
    parser.add_argument('--json', metavar='PATH', help='write the metrics as JSON')
    parser.add_argument('--stride', type=int, default=E.DEFAULT_EVAL_STRIDE,
                        help='evaluation stride [samples] (default %(default)s)')
    parser.add_argument('--split', choices=('test', 'train'), default='test')
    parser.add_argument('--labels', choices=LABELS, default=None,
                        help="what to score against (default: the dataset's, else reference)")
    parser.add_argument('--wrench-topic', default=topics.WRIST, metavar='TOPIC',
                        help='the wrist topic in the trial bags (default %(default)s)')
    parser.add_argument('--reference-topic', default=topics.REFERENCE, metavar='TOPIC',
                        help='the reference topic in the trial bags (default %(default)s)')


def run(args):
    import sys
    from pathlib import Path
    from grinding_force_estimator.evaluation import evaluate as E
    from grinding_force_estimator.training.dataset import (manifest_hash, manifest_labels,
                                                           trial_entries)
    from grinding_force_estimator.io import atomic
    from grinding_force_estimator.estimator.model_file import load_model
    est = load_model(args.model)
    labels = args.labels or manifest_labels(args.data)
    if labels != 'reference':
        print(f'gfe evaluate: scoring against the {labels} labels (no reference sensor): the '
              'errors include the sensor\'s own', file=sys.stderr)
    # each trial bag is read a chunk at a time, its rate checked first
    result = E.evaluate_dataset({'model': est}, Path(args.data), split=args.split,
                                stride=args.stride, wrench_topic=args.wrench_topic,
                                reference_topic=args.reference_topic, labels=labels)['model']
    for name, m in result['trials'].items():
        print(f'{name:40s} RMSE {m["rmse"]:.4f} N  MAE {m["mae"]:.4f} N  '
              f'max {m["max_error"]:.4f} N  ({m["n"]} samples)')
    o = result['overall']
    print(f'{"overall":40s} RMSE {o["rmse"]:.4f} N  MAE {o["mae"]:.4f} N  '
          f'max {o["max_error"]:.4f} N  ({o["n"]} samples)')
    levels = E.per_level({'model': result}, trial_entries(args.data, args.split))
    if any(lv is not None for lv in levels['model']):
        print('per force level:')
        for line in E.per_level_lines(levels):
            print('  ' + line)
    if args.json:
        atomic.write_json(args.json, {
            'model': str(Path(args.model).resolve()), 'kind': est.kind,
            'data_dir': str(Path(args.data).resolve()),
            'manifest_sha256': manifest_hash(args.data), 'split': args.split,
            'stride': args.stride, 'labels': labels, **result,
            'per_level': list(levels['model'].values())})
    return 0
