"""``gfe bench replay``: ``gfe replay --out`` end to end on 1, 10 and 60 minutes of signal.

For each length a bag is generated (the wrist and reference topics of one simulated 'profile'
trial with contacts at several force levels and air between them, repeated with continuous
stamps to the length; written with :class:`~grinding_force_estimator.io.bags.BagWriter`), then
``gfe replay BAG --out OUT`` runs in a child process. Reported per length: wall time, times real
time (signal length / wall time, process start and imports included), its CPU time (the worker
process included), its peak RSS (``os.wait4``'s ``ru_maxrss``) and the peak of the summed RSS
of all its processes (the replay and its worker, sampled from /proc every 0.1 s). The growth
curve is the point: peak memory must not grow with the bag's length. Targets (issue 16): 60
min at >= 50x real time, peak RSS <= 400 MB, and the 60-minute bag's peak within 50 MB of the
1-minute bag's.
"""

from grinding_force_estimator.io import topics

HELP = 'gfe replay --out on 1, 10 and 60 min of signal: x real time and peak RSS'

TARGET_X = 50.0
TARGET_RSS_MB = 400.0
TARGET_GROWTH_MB = 50.0


def add_arguments(p):
    p.add_argument('--minutes', default='1,10,60',
                   help='signal lengths [min], comma-separated (default 1,10,60)')
    p.add_argument('--dir', default=None, help='work directory for the bags (default: a '
                                               'temporary directory, removed afterwards)')
    p.add_argument('--model', default=None, help='model file (default: the shipped one)')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    p.add_argument('--workers', type=int, default=None,
                   help='gfe replay --workers (default: its default)')
    p.add_argument('--keep', action='store_true', help='keep the bags in --dir')


def _tile(minutes, trial, path, storage):
    """A bag of ``minutes`` of the trial's signal repeated, written a chunk at a time."""
    import numpy as np
    from grinding_force_estimator.io import bags
    n = int(round(minutes * 60_000))
    period = trial['wrist'].shape[0]
    t0 = 1_000_000_000_000
    with bags.BagWriter(path, storage) as w:
        w.write_metadata({'bench': 'replay', 'minutes': minutes}, t0)
        for s in range(0, n, 1 << 16):
            k = np.arange(s, min(n, s + (1 << 16)))
            stamps = t0 + k.astype(np.int64) * 1_000_000
            rows = k % period
            w.write_series({
                topics.WRIST: bags.WrenchSeries(stamps, trial['wrist'][rows],
                                                    topics.FRAME_WRIST),
                topics.REFERENCE: bags.WrenchSeries(stamps, trial['reference'][rows],
                                                        topics.FRAME_REFERENCE)})
    return path


def _signal():
    """One simulated 'profile' trial after its tare: contacts at 0.5-6.5 N with air."""
    import numpy as np
    from grinding_force_estimator.sim.scenarios import (TrialSpec, profile_duration_s,
                                                        run_trial, step_profile)
    from grinding_force_estimator.sim.sensor import SensorParams
    contacts = (step_profile([1.0, 4.0], 3.0), step_profile([6.5, 2.5], 3.0),
                step_profile([0.5], 3.0))
    spec = TrialSpec(kind='profile', contacts=contacts, seed=7, sensor=SensorParams(),
                     force_command_n=0.0, duration_s=profile_duration_s(contacts))
    r = run_trial(spec)
    k0 = int(np.searchsorted(r.stamps_ns, r.metadata['tare_ns'])) + 1
    return {'wrist': r.wrist[k0:], 'reference': r.reference[k0:]}


def _tree_rss_mb(pid):
    """RSS of a process and all its descendants [MB], from /proc (0 when it is gone)."""
    from pathlib import Path
    parent, rss = {}, {}
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / 'stat').read_text()
            parent[int(d.name)] = int(stat[stat.rindex(')') + 2:].split()[1])
            for line in (d / 'status').read_text().splitlines():
                if line.startswith('VmRSS:'):
                    rss[int(d.name)] = int(line.split()[1])
        except (OSError, ValueError):
            continue
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo += [c for c, pp in parent.items() if pp == p]
    return total / 1024.0


def _replay(bag, out, args):
    import os
    import subprocess
    import sys
    import time
    cmd = [sys.executable, '-m', 'grinding_force_estimator', 'replay', str(bag), '--out',
           str(out), '--progress', 'off', '--storage', args.storage]
    if args.model:
        cmd += ['--model', args.model]
    if args.workers:
        cmd += ['--workers', str(args.workers)]
    import threading
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    tree = [0.0]
    stop = threading.Event()

    def sample():       # the process tree's RSS (the worker process included), every 0.1 s
        while not stop.is_set():
            tree[0] = max(tree[0], _tree_rss_mb(proc.pid))
            stop.wait(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    err = proc.stderr.read()
    stop.set()
    sampler.join()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        from grinding_force_estimator.errors import GfeError
        raise GfeError(f'gfe replay failed ({proc.returncode}): {err.decode()[-2000:]}')
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime, tree[0]


def run(args):
    import os
    import shutil
    import sys
    import tempfile
    from pathlib import Path

    from grinding_force_estimator.errors import ConfigError
    try:
        minutes = [float(m) for m in args.minutes.split(',') if m.strip()]
    except ValueError:
        raise ConfigError(f'--minutes={args.minutes!r}: expected numbers like 1,10,60') \
            from None
    if not minutes or min(minutes) <= 0:
        raise ConfigError(f'--minutes={args.minutes!r}: expected positive lengths')
    own = args.dir is None
    work = Path(tempfile.mkdtemp(prefix='gfe-bench-replay-')) if own else Path(args.dir)
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        print('simulating the signal (one profile trial)...', file=sys.stderr, flush=True)
        trial = _signal()
        for m in minutes:
            bag = work / f'bench_{m:g}min'
            out = work / f'bench_{m:g}min_out'
            for p in (bag, out):
                shutil.rmtree(p, ignore_errors=True)
            print(f'writing {m:g} min of signal...', file=sys.stderr, flush=True)
            _tile(m, trial, bag, args.storage)
            size = sum(f.stat().st_size for f in bag.rglob('*') if f.is_file())
            print(f'gfe replay {bag.name} --out ...', file=sys.stderr, flush=True)
            wall, rss, cpu, tree = _replay(bag, out, args)
            rows.append({'minutes': m, 'bag_mb': round(size / 2 ** 20, 1),
                         'wall_s': round(wall, 2), 'x_real_time': round(m * 60 / wall, 1),
                         'cpu_s': round(cpu, 2), 'peak_rss_mb': round(rss, 1),
                         'peak_rss_all_processes_mb': round(tree, 1)})
            if not args.keep:
                shutil.rmtree(bag, ignore_errors=True)
                shutil.rmtree(out, ignore_errors=True)
    finally:
        if own and not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    longest, shortest = max(rows, key=lambda r: r['minutes']), min(rows,
                                                                   key=lambda r: r['minutes'])
    growth = longest['peak_rss_all_processes_mb'] - shortest['peak_rss_all_processes_mb']
    res = {'runs': rows, 'cpus': os.cpu_count(), 'load_avg_1min': round(os.getloadavg()[0], 2),
           'growth_mb': round(growth, 1),
           'targets': {'x_real_time': TARGET_X, 'peak_rss_mb': TARGET_RSS_MB,
                       'growth_mb': TARGET_GROWTH_MB}}
    res['ok'] = (longest['x_real_time'] >= TARGET_X
                 and longest['peak_rss_all_processes_mb'] <= TARGET_RSS_MB
                 and growth <= TARGET_GROWTH_MB)
    print(f"{'signal':>8}  {'bag':>9}  {'wall':>8}  {'x real time':>11}  {'CPU':>8}  "
          f"{'peak RSS':>9}  {'all processes':>13}")
    for r in rows:
        print(f"{r['minutes']:>5g} min  {r['bag_mb']:>6.0f} MB  {r['wall_s']:>6.1f} s  "
              f"{r['x_real_time']:>10.1f}x  {r['cpu_s']:>6.1f} s  {r['peak_rss_mb']:>6.0f} MB  "
              f"{r['peak_rss_all_processes_mb']:>10.0f} MB")
    print(f"peak RSS growth {shortest['minutes']:g} -> {longest['minutes']:g} min: "
          f"{growth:+.0f} MB (target <= {TARGET_GROWTH_MB:g}); targets: >= {TARGET_X:g}x, "
          f"<= {TARGET_RSS_MB:g} MB; load average {res['load_avg_1min']} on {res['cpus']} "
          'CPUs (a shared machine: times vary with load)')
    return res
