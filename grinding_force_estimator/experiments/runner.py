"""``gfe reproduce``: every experiment of the reproduction in order, into ``OUT/report.json``,
``OUT/tables.md`` and the figures (:func:`run`).

The reproduction is a list of steps (:data:`STEPS`). Each step takes the :class:`Reproduction`
that the steps before it filled in (datasets, model files, evaluation results, the report so
far) and either fills in more of it or returns a dict of report entries, which are added in
the order of the steps. A new experiment is a module of this package and one more step.
"""

import time
from dataclasses import dataclass, field
from pathlib import Path

from grinding_force_estimator.training.dataset import load_trials
from grinding_force_estimator.training.windows import DEFAULT_TRAIN_STRIDE
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.experiments.paper import CASES
from grinding_force_estimator.experiments import air, cases, datasets, drift, figures, \
    floor, friction, frequency, heldout, hysteresis, lag, law, low_band, paper, ship, tables, \
    tared, train_eval, zero_pad
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.io import atomic

#: Settings of the full run and the quick run.
FULL = {'epochs': T.PAPER.epochs, 'train_stride': DEFAULT_TRAIN_STRIDE, 'eval_stride': 1,
        'batch_size': T.PAPER.batch_size, 'lr': T.PAPER.lr, 'seed': 0, 'quick': False}
QUICK = {'epochs': 200, 'train_stride': 32, 'eval_stride': 8, 'batch_size': 256,
         'lr': T.PAPER.lr, 'seed': 0, 'quick': True}


@dataclass
class Reproduction:
    """What one run of the reproduction has at hand; the steps fill it in.

    ``dirs``: dataset name -> directory; ``air_dir``: the in-air recordings; ``paths``: model
    name -> model file; ``training``: model name -> training summary; ``results``: case ->
    ``evaluation.evaluate_trials`` result; ``series``: case -> trial -> signals;
    ``lag_series``: the lag experiment's signals for its figure; ``report``: the report so
    far; ``timings``: stage -> seconds.
    """

    out_dir: Path
    quick: bool
    jobs: int
    settings: dict
    progress: object
    ship: object = None
    simulate: object = None
    dirs: dict = field(default_factory=dict)
    air_dir: Path = None
    train_trials: list = None
    specs: dict = None
    paths: dict = None
    training: dict = None
    results: dict = None
    series: dict = None
    lag_series: dict = None
    report: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    @property
    def cache(self):
        return self.out_dir / 'cache'


@dataclass(frozen=True)
class Step:
    """One step: ``fn(reproduction) -> dict of report entries or None``; ``timing``: the key
    of ``report['timings']`` its run time [s] goes to (None: not timed)."""

    name: str
    fn: object
    timing: str = None


# ----- the steps ----------------------------------------------------------------------------
def _simulate(r):
    r.dirs = (r.simulate or datasets.simulate_datasets)(r.cache, r.quick, r.jobs, r.progress)


def _air_data(r):
    r.air_dir = air.air_dataset(r.cache / 'air', **(air.AIR_QUICK if r.quick else air.AIR_FULL),
                                progress=r.progress)


def _train_features(r):
    r.specs = train_eval.model_specs(r.settings)
    r.train_trials = load_trials(r.dirs['data1'], split='train')
    train_eval.cache_features(r.dirs['data1'], r.specs, r.settings, r.train_trials)


def _train(r):
    models_dir = r.cache / 'models'
    paths, training = train_eval.train_models(r.specs, r.dirs['data1'], r.air_dir,
                                              r.train_trials, r.settings, models_dir, r.jobs,
                                              r.progress)
    r.paths.update(paths)
    r.training.update(training)
    r.train_trials = None


def _law_data(r):
    r.dirs['calibration'] = law.simulate(r.cache, r.quick, r.jobs, r.progress)


def _law_train(r):
    r.paths, r.training = law.train(r.dirs['calibration'], r.air_dir, r.settings,
                                    r.cache / 'models', r.progress)


def _evaluate(r):
    r.results, r.series = train_eval.evaluate_models(
        {n: r.dirs[n] for n in CASES.values()}, r.paths, r.settings, r.jobs, r.progress,
        extra=law.COMPARED)


def _law_table(r):
    levels = law.per_level(r.dirs['calibration'], r.paths, r.settings['eval_stride'])
    return {'law_model': law.law_table(r.results, levels)}


def _heldout(r):
    rep = heldout.run(r.cache / 'heldout', quick=r.quick, progress=r.progress,
                      figure=r.out_dir / 'fig_heldout_calibration.png')
    return {'heldout_levels': {k: rep[k] for k in ('settings', 'design', 'pooled', 'targets',
                                                   'wall_time_s')}}


def _drift(r):
    rep = drift.run(r.cache / 'drift', quick=r.quick, progress=r.progress,
                    figure_path=r.out_dir / 'fig_drift.png')
    return {'drift': {k: rep[k] for k in ('settings', 'matrix', 'targets', 'fusion',
                                          'wall_time_s')}}


def _settings(r):
    return {
        'paper': paper.PAPER,
        'training': r.training,
        'settings': {**r.settings, 'jobs': r.jobs, 'label': 'reference force.z at the last '
                     'sample of the window', 'window': 512, 'stft_pad_mode': T.PAPER.pad_mode,
                     'datasets': {n: datasets.dataset_summary(d) for n, d in r.dirs.items()}},
        'seeds': {'training': r.settings['seed'],
                  'datasets': {n: datasets.dataset_seeds(d) for n, d in r.dirs.items()}},
    }


def _lag(r):
    result, r.lag_series = lag.lag_experiment(r.cache / 'lag', r.paths, r.quick, r.progress)
    return {'lag': result}


def _figures(r):
    return {'figures': figures.make_all(r.out_dir, r.report, r.dirs, r.series, r.paths,
                                        r.progress, lag_series=r.lag_series)}


def _ship(r):
    if r.ship is None:
        return None
    return {'shipped_models': ship.ship_model(r.paths, r.results, r.dirs, r.settings, r.ship,
                                              law.LAW_MODEL, law.LAW_FUSED)}


#: The reproduction, in order (the report's entries come in this order).
STEPS = (
    Step('datasets', _simulate, 'simulate_s'),
    Step('in-air recordings', _air_data),
    Step('calibration data', _law_data, 'simulate_calibration_s'),
    Step('shipped models', _law_train, 'train_law_s'),
    Step('training features', _train_features, 'train_features_s'),
    Step('training', _train, 'train_s'),
    Step('evaluation', _evaluate, 'evaluate_s'),
    Step('shipped models per level', _law_table),
    Step('frequency floor', lambda r: {'frequency_floor': floor.frequency_floor(
        r.dirs['calibration'], r.quick, r.progress)}),
    Step('cases a-d', lambda r: cases.error_tables(r.results)),
    Step('low-band deletion', lambda r: {'low_band_deletion':
                                         low_band.low_band_table(r.results)}),
    Step('frequency methods', lambda r: {'frequency_methods':
                                         frequency.frequency_table(r.results)}),
    Step('zero padding', lambda r: {'zero_padding': zero_pad.zero_pad_table(r.results)}),
    Step('bias and per-trial RMSE', lambda r: cases.bias_tables(r.results)),
    Step('tared-sensor labels', lambda r: {'tared_sensor_labels':
                                           tared.tared_table(r.results)}),
    Step('in-air model', lambda r: {'air_model': air.air_table(r.results)}),
    Step('settings and seeds', _settings),
    Step("the paper's claims", lambda r: {'patterns': paper.patterns(r.report)}),
    Step('friction diagnostic', lambda r: {'friction_diagnostic': friction.friction_diagnostic(
        r.series, r.dirs)}),
    Step('hysteresis', lambda r: {'hysteresis': hysteresis.hysteresis_summary(
        r.dirs.get('hysteresis'), {m: r.paths[m] for m in ('lpf', 'cnn_ms')})},
        'hysteresis_s'),
    Step('lag', _lag, 'lag_s'),
    Step('held-out levels', _heldout, 'heldout_s'),
    Step('drift immunity', _drift, 'drift_s'),
    Step('figures', _figures, 'figures_s'),
    Step('ship', _ship),
)


#: Steps that need nothing from the steps before them but the calibration recording: they can
#: be rerun alone into an existing report (``gfe reproduce --only``).
STANDALONE = ('calibration data', 'frequency floor', 'drift immunity', 'held-out levels')


def select_steps(names):
    """The steps of :data:`STANDALONE` named in ``names`` (in the reproduction's order, with
    the calibration recording first when the floor needs it)."""
    names = set(names)
    unknown = sorted(names - set(STANDALONE))
    if unknown:
        raise ConfigError(f'--only {", ".join(unknown)}: only these steps run alone: '
                          f'{", ".join(STANDALONE)}')
    if 'frequency floor' in names:
        names.add('calibration data')
    return tuple(s for s in STEPS if s.name in names)


def run(out_dir, quick=False, jobs=2, ship=None, progress=to_stderr, simulate=None,
        settings=None, steps=STEPS, merge=False):
    """Run the reproduction into ``out_dir``; returns the report dict.

    ``ship``: a directory to write ``cnn_ms.npz``, ``fused.npz`` and their reports into (the
    shipped models), or None. ``simulate``: ``f(cache_dir, quick, jobs, progress) -> {name: Path}``
    (default :func:`datasets.simulate_datasets`). ``settings`` overrides :data:`FULL` /
    :data:`QUICK`. ``steps``: the steps to run (default :data:`STEPS`). ``merge``: update the
    entries of ``out_dir/report.json`` that these steps make and keep the others (a report of
    the same mode), then write tables.md anew from it.
    """
    t_run = time.perf_counter()
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f'jobs={jobs!r}: must be an integer >= 1')
    r = Reproduction(out_dir=Path(out_dir), quick=quick, jobs=jobs,
                     settings=dict(QUICK if quick else FULL, **(settings or {})),
                     progress=progress, ship=ship, simulate=simulate)
    (r.cache / 'models').mkdir(parents=True, exist_ok=True)
    mode = 'quick' if quick else 'full'
    if merge:
        old = _existing_report(r.out_dir, mode)
        r.timings.update(old.pop('timings', {}))
        r.report.update(old)
    r.report.update({'schema_version': 1, 'mode': mode})
    for step in steps:
        t0 = time.perf_counter()
        entries = step.fn(r)
        if step.timing is not None:
            r.timings[step.timing] = time.perf_counter() - t0
        if entries:
            r.report.update(entries)
    report = r.report
    report['timings'] = {k: round(v, 1) for k, v in r.timings.items()}
    if not merge:
        report['run_time_s'] = round(time.perf_counter() - t_run, 1)
    atomic.write_json(r.out_dir / 'report.json', report)
    atomic.write_text(r.out_dir / 'tables.md', tables.tables_markdown(report))
    progress(f'[reproduce] wrote {r.out_dir / "report.json"} and {r.out_dir / "tables.md"} '
             f'({time.perf_counter() - t_run:.0f} s)')
    return report


def _existing_report(out_dir, mode):
    """The report a merge updates: ``out_dir/report.json`` of the same mode."""
    import json
    path = Path(out_dir) / 'report.json'
    if not path.is_file():
        raise ConfigError(f'--only needs an existing report to update: {path} does not exist')
    old = json.loads(path.read_text())
    if old.get('mode') != mode:
        raise ConfigError(f'{path} is a {old.get("mode")!r} run; --only updates it only in '
                          f'the same mode ({mode!r})')
    return old
