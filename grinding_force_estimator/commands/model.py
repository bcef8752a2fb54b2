"""``gfe model``: look into a model file, or convert an old one."""

HELP = 'show what a model file holds (info) or convert a format-1 file (convert)'
DESCRIPTION = """\
gfe model info FILE
  Prints the kind, the file format, the feature settings, the parameter count and the
  training facts of a model file (numpy alone reads format 2).
gfe model convert OLD NEW
  Rewrites any readable model file as format 2 (weights numpy reads + JSON meta). Format 1
  files (earlier releases, torch.save) need torch to read, once; the node and gfe replay then
  load the new file without torch."""


def add_arguments(parser):
    sub = parser.add_subparsers(dest='action', metavar='ACTION')
    sub.required = True
    info = sub.add_parser('info', help='print what a model file holds')
    info.add_argument('file', metavar='FILE')
    conv = sub.add_parser('convert', help='rewrite a model file as format 2')
    conv.add_argument('src', metavar='OLD')
    conv.add_argument('dst', metavar='NEW')


def run(args):
    import json
    import sys
    from grinding_force_estimator.estimator import model_file as MF
    from grinding_force_estimator.estimator.forward import count_parameters
    if args.action == 'convert':
        out = MF.convert_model(args.src, args.dst)
        print(f'gfe model convert: wrote {out} (format {MF.FORMAT_VERSION})', file=sys.stderr)
        return 0
    est = MF.load_model(args.file)
    n = count_parameters(est.arch) if est.arch else 0
    c = est.feature_config
    print(f'{args.file}: kind {est.kind}, name {est.name!r}, format '
          f'{MF.file_format_version(args.file)}, {n} parameters')
    print(f'  features: {c.representation} {c.shape} at {c.sample_rate_hz:g} Hz, window '
          f'{c.window}, frame {c.frame}, hop {c.hop}, pad {c.pad_mode}, bands dropped '
          f'{c.drop_low} low / {c.drop_high} high')
    if est.fusion is not None:
        print(f'  fusion: {json.dumps(est.fusion.to_dict(), sort_keys=True)}')
    training = est.meta.get('training') or {}
    keep = ('kind', 'labels', 'epochs', 'seed', 'train_rmse', 'val_rmse', 'label_min_n',
            'label_max_n', 'spindle_hz_range', 'plausibility_n', 'manifest_sha256')
    facts = {k: training[k] for k in keep if k in training}
    print(f'  training: {json.dumps(facts, sort_keys=True)}')
    return 0
