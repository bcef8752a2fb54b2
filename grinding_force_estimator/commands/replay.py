"""``gfe replay``: not implemented yet (placeholder until its issue lands)."""

HELP = 'replay (not implemented yet)'
DESCRIPTION = 'Not implemented yet.'


def add_arguments(parser):
    pass


def run(args):
    from grinding_force_estimator.errors import GfeError
    raise GfeError('gfe replay is not implemented yet')
