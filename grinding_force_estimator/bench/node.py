"""``gfe bench node``: placeholder until its issue lands."""

HELP = 'node benchmark (not implemented yet)'


def add_arguments(parser):
    pass


def run(args):
    from grinding_force_estimator.errors import GfeError
    raise GfeError('gfe bench node is not implemented yet')
