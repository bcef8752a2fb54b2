"""``gfe bench sim``: placeholder until its issue lands."""

HELP = 'sim benchmark (not implemented yet)'


def add_arguments(parser):
    pass


def run(args):
    from grinding_force_estimator.errors import GfeError
    raise GfeError('gfe bench sim is not implemented yet')
