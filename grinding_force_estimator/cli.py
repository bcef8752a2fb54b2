"""The ``gfe`` command line: thin argument parsing over the package's modules.

Each subcommand lives in :mod:`grinding_force_estimator.commands.<name>` and provides
``HELP`` (one line), ``DESCRIPTION`` (what it reads and writes), ``add_arguments(parser)`` and
``run(args) -> int``. Command modules import heavy libraries (torch, MuJoCo, rclpy) inside
``run`` so that ``gfe --help`` stays fast.
"""

import argparse
import importlib
import sys

from grinding_force_estimator.errors import GfeError

#: Subcommands in the order ``gfe --help`` lists them.
COMMANDS = ('simulate', 'dataset', 'train', 'evaluate', 'reproduce', 'replay', 'model', 'bench',
            'demo')


def _load(name):
    return importlib.import_module(f'grinding_force_estimator.commands.{name}')


def build_parser():
    """Return the ``gfe`` argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog='gfe',
        description='Drift-free grinding force estimation from the vibration frequency of a '
                    'wrist F/T signal: simulate data, train and evaluate models, reproduce the '
                    'paper, replay bags, benchmark, and run the closed-loop demo.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    for name in COMMANDS:
        module = _load(name)
        p = sub.add_parser(name, help=module.HELP, description=module.DESCRIPTION,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv=None):
    """Entry point of ``gfe``; returns the process exit code."""
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except GfeError as exc:
        print(f'gfe {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'gfe {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
