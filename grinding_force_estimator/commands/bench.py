"""``gfe bench {features,sim,node,replay}``: performance benchmarks (not timed tests).

Each target lives in a module of :data:`TARGETS` (``bench/features.py``, ``bench/sim.py``;
the node benchmark imports rclpy, so it is ``nodes/bench_node.py``) with
``add_arguments(parser)`` and ``run(args) -> dict``; the result is printed as a table and,
with ``--json PATH``, written as JSON. Numbers are measured side by side in one run and
reported as ratios, because this machine is shared and noisy.
"""

import importlib
from grinding_force_estimator.io import atomic

HELP = 'benchmark features+model, the simulator, the ROS node or bag replay'
DESCRIPTION = """\
Benchmarks. Targets:
  features  per-window features + TDNN latency (p50/p99 us) against librosa + eager PyTorch,
            and batch per-sample estimation speed as times real time
  sim       offline simulator speed (times real time) and full-dataset generation time
  node      1 kHz WrenchStamped through the force_estimator node vs a bare relay node:
            lost messages, latency p50/p99/max, CPU per message
  replay    gfe replay --out end to end on 1, 10 and 60 minutes of signal: times real time
            and the peak RSS of each run (the memory growth curve)
Output: a table on stdout; --json PATH writes the numbers."""

#: Target -> the module that implements it.
TARGETS = {'features': 'grinding_force_estimator.bench.features',
           'sim': 'grinding_force_estimator.bench.sim',
           'node': 'grinding_force_estimator.nodes.bench_node',
           'replay': 'grinding_force_estimator.bench.replay'}


def add_arguments(parser):
    sub = parser.add_subparsers(dest='target', metavar='TARGET')
    sub.required = True
    for name, module_name in TARGETS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        p.add_argument('--json', metavar='PATH', help='write the results as JSON to PATH')
        module.add_arguments(p)
        p.set_defaults(_bench=module.run)


def run(args):
    result = args._bench(args)
    if args.json:
        atomic.write_json(args.json, result, indent=2)
        print(f'wrote {args.json}')
    return 0 if result.get('ok', True) else 1
