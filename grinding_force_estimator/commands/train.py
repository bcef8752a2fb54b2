"""``gfe train``: not implemented yet (placeholder until its issue lands)."""

HELP = 'train (not implemented yet)'
DESCRIPTION = 'Not implemented yet.'


def add_arguments(parser):
    pass


def run(args):
    from grinding_force_estimator.errors import GfeError
    raise GfeError('gfe train is not implemented yet')
