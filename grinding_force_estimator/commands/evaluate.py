"""``gfe evaluate``: not implemented yet (placeholder until its issue lands)."""

HELP = 'evaluate (not implemented yet)'
DESCRIPTION = 'Not implemented yet.'


def add_arguments(parser):
    pass


def run(args):
    from grinding_force_estimator.errors import GfeError
    raise GfeError('gfe evaluate is not implemented yet')
