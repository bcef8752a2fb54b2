"""``gfe dataset``: a training/evaluation dataset from a robot's own recorded bags.

Input: rosbag2 directories (mcap or sqlite3, metadata versions 4-9) or bare ``.mcap`` files as
``ros2 bag record`` writes them, any number, each holding the wrist wrench topic (any name) and
optionally a reference wrench topic, at the model's rate, with one or several contacts (air,
approach, contact, retract, ...). No manifest and no hand-written contact times.

Per bag, two passes over its chunks (bounded memory, any length):

1. **Survey** (:func:`survey_bag`): the input rate (refused when it is not the model's, before
   any other work), gaps, repeated or older stamps (dropped, counted), non-finite samples and
   saturation (refused), and the level traces of the six axes; then
   :func:`training.contacts.detect` finds the contacts (refused when none).
2. **Trials** (:func:`_write_trials`): one trial bag per contact, from the middle of the air
   before it to the middle of the air after it (not across a gap), with the package's topic
   names (``/ft_sensor/wrench``, ``/worktable/wrench`` when there is a reference, and the
   trial's metadata), so that ``gfe train``/``gfe evaluate`` read it as they read a simulated
   dataset.

Each trial's contact phase (the windows ``gfe train``/``evaluate`` use) is ``[start + W, end -
W]`` with ``W`` the model's window: every window ending in it lies wholly in the contact, and
the touch-down and retract transients (shorter than one window) fall outside. Contacts are split
into train and test by force level (every :data:`TEST_EVERY`-th contact of the level-sorted
list is a test trial, so the test levels lie between training levels). The directory
(``manifest.json``, ``train/``, ``test/``, ``plots/<bag>.png`` with the detected contacts over
the force trace) is written under a temporary name and renamed when complete: a refusal or an
error leaves nothing.
"""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from grinding_force_estimator.training import contacts as C
from grinding_force_estimator.training.dataset import LABELS
from grinding_force_estimator.errors import BagError, GfeError, InputError
from grinding_force_estimator.estimator.runtime import check_rate, stream_rate_hz
from grinding_force_estimator.io import atomic, bags, topics

FORMAT = 'gfe-dataset/1'
#: Every TEST_EVERY-th contact of the level-sorted contacts is a test trial.
TEST_EVERY = 5


@dataclasses.dataclass
class Survey:
    """What pass 1 found in one bag (see the module docstring). Times [ns], forces [N]."""

    path: Path
    storage: str
    rate_hz: float
    samples: int
    start_ns: int
    end_ns: int
    dropped: int                    # repeated or older stamps
    gaps: list                      # [(after_ns, before_ns)] stamp gaps above max_gap
    has_reference: bool
    detection: object               # contacts.Detection
    frame_id: str

    @property
    def contacts(self):
        return self.detection.contacts

    @property
    def duration_s(self):
        return (self.end_ns - self.start_ns) / 1e9


def _monotonic(stamps, last):
    """Mask of the samples whose stamp is above every kept stamp before it (and ``last``)."""
    prev = np.maximum.accumulate(np.concatenate([[last], stamps[:-1]])) if last is not None \
        else np.concatenate([[stamps[0] - 1], np.maximum.accumulate(stamps[:-1])])
    return stamps > prev


def survey_bag(path, wrench_topic, reference_topic, estimator, labels, max_gap_s,
               saturation_n, clip_samples):
    """Pass 1 over one bag (see the module docstring); raises :class:`InputError` /
    :class:`BagError` for what cannot serve: a wrong rate, no contact, a saturated or
    non-finite signal, no reference topic with ``labels='reference'``."""
    fc = estimator.feature_config
    with bags.open_bag(path, require=(wrench_topic,), wrench=(wrench_topic,),
                       options={wrench_topic: '--wrench-topic'}) as reader:
        has_ref = bool(reference_topic and reader.counts.get(reference_topic))
        if labels == 'reference' and not has_ref:
            raise InputError(f'{path}: no reference topic {reference_topic!r}; '
                             + reader.topic_hint('--reference-topic', {wrench_topic})
                             + '; or pass --labels tared-sensor to label with the tared wrist '
                             'sensor (docs/calibration.md)')
        if has_ref:
            reader.check(wrench=(reference_topic,))
        trace = last = frame = first = None
        n = dropped = 0
        gaps, prev = [], None
        gap_ns = int(round(max_gap_s * 1e9))
        clipping = _Clipping(clip_samples)
        for chunk in reader.chunks([wrench_topic]):
            s = chunk[wrench_topic].wrenches()
            if trace is None:
                rate = stream_rate_hz(s.stamps_ns)
                ok, msg = check_rate(estimator, rate)
                if not ok:
                    raise InputError(f'{path} topic {wrench_topic}: {msg}; refusing the bag '
                                     '(a dataset for this model must be recorded at '
                                     f'{estimator.sample_rate_hz:g} Hz)')
                trace = C.LevelTrace(estimator.sample_rate_hz, fc)
                frame = s.frame_id
            bad = s.non_finite_rows
            if bad.size:
                raise InputError(f'{path}: topic {wrench_topic} has non-finite samples (NaN or '
                                 f'Inf), the first at stamp {int(s.stamps_ns[bad[0]])} ns; '
                                 'refusing the bag')
            keep = _monotonic(s.stamps_ns, last)
            dropped += int(keep.size - keep.sum())
            st, v = s.stamps_ns[keep], s.values[keep]
            if st.size == 0:
                continue
            big = np.abs(v[:, :3]).max(axis=0)
            if big.max() > saturation_n:
                k = int(np.flatnonzero(np.abs(v[:, :3]).max(axis=1) > saturation_n)[0])
                raise InputError(f'{path}: the force reaches {big.max():.1f} N at stamp '
                                 f'{int(st[k])} ns, beyond saturation_n {saturation_n:g} N: a '
                                 'saturated sensor; refusing the bag')
            clipping.add(v[:, :3], st)
            d = np.diff(np.concatenate([[prev if prev is not None else st[0]], st]))
            for k in np.flatnonzero(d > gap_ns).tolist():
                gaps.append((int(st[k - 1]) if k else int(prev), int(st[k])))
            first = int(st[0]) if first is None else first
            prev = last = int(st[-1])
            n += st.size
            trace.add(st, v)
        if trace is None or n == 0:
            raise BagError(f'{path}: topic {wrench_topic} has no usable samples')
        clipping.check(path)
        ts, lv = trace.finish()
        det = C.detect(ts, lv, trace.trace_rate_hz, trace.f_lo, trace.window_s, trace.frame_s)
        survey = Survey(Path(path), reader.storage, rate, n, first, last, dropped, gaps,
                        has_ref, det, frame)
    if not survey.contacts:
        raise InputError(f'{path}: no contact found: the force never rose more than '
                         f'{det.k_hi:.1f} x its noise ({det.sigma_n:.3f} N) above the in-air '
                         'level; refusing the bag')
    return survey


class _Clipping:
    """A clipped force axis: at least ``samples`` consecutive samples at the axis' most
    extreme value of the whole bag (a sensor at its range limit reads a flat top; the
    spindle's vibration changes the value every sample otherwise). Judged at the end, against
    the bag's final extremes, so a quiet stretch before the first contact is no clip."""

    def __init__(self, samples):
        self.samples = samples
        self.extreme = np.zeros(3)
        self.run = np.zeros(3, np.int64)        # the run at the extreme still open
        self.longest = np.zeros(3, np.int64)    # the longest run at the extreme
        self.at_ns = np.zeros(3, np.int64)

    def add(self, force, stamps):
        for ax in range(3):
            x = np.abs(force[:, ax])
            top = x.max()
            if top > self.extreme[ax]:
                self.extreme[ax], self.run[ax], self.longest[ax] = top, 0, 0
            at = x == self.extreme[ax]
            if not at.any():
                self.run[ax] = 0
                continue
            edges = np.flatnonzero(np.diff(np.concatenate([[0], at.astype(np.int8), [0]])))
            starts, ends = edges[::2], edges[1::2]
            lengths = ends - starts
            if starts[0] == 0:
                lengths[0] += self.run[ax]
            k = int(np.argmax(lengths))
            if lengths[k] > self.longest[ax]:
                self.longest[ax] = lengths[k]
                self.at_ns[ax] = int(stamps[starts[k]])
            self.run[ax] = lengths[-1] if ends[-1] == x.size else 0

    def check(self, path):
        for ax in range(3):
            if self.extreme[ax] > 0 and self.longest[ax] >= self.samples:
                raise InputError(f'{path}: force axis {"xyz"[ax]} stays at its extreme '
                                 f'{self.extreme[ax]:.3f} N for {int(self.longest[ax])} samples '
                                 f'from stamp {int(self.at_ns[ax])} ns: a clipped (saturated) '
                                 'sensor; refusing the bag')


@dataclasses.dataclass
class TrialPlan:
    """One trial: its span ``[from_ns, to_ns]`` in the bag, the contact and its phase."""

    name: str
    survey: Survey
    index: int
    contact: object
    from_ns: int
    to_ns: int
    phase_ns: tuple
    split: str = 'train'


def plan_trials(survey, window_s):
    """Trials of a surveyed bag: ``(plans, skipped)``; ``skipped`` lists (contact index, why)
    for contacts too short for a window or with a gap inside."""
    cs = survey.contacts
    w = int(round(window_s * 1e9))
    plans, skipped = [], []
    for i, c in enumerate(cs):
        lo = survey.start_ns if i == 0 else (cs[i - 1].end_ns + c.start_ns) // 2
        hi = survey.end_ns if i + 1 == len(cs) else (c.end_ns + cs[i + 1].start_ns) // 2
        for a, b in survey.gaps:      # not across a gap
            if a < c.start_ns and b > lo:
                lo = b
            if b > c.end_ns and a < hi:
                hi = a
        inside = [g for g in survey.gaps if g[1] > c.start_ns and g[0] < c.end_ns]
        phase = (c.start_ns + w, c.end_ns - w)
        if inside:
            skipped.append((i, f'a {(inside[0][1] - inside[0][0]) / 1e6:.0f} ms gap inside'))
        elif not c.complete:
            skipped.append((i, 'the bag ends in this contact'))
        elif phase[1] <= phase[0]:
            skipped.append((i, f'shorter than two windows ({c.duration_s:.2f} s)'))
        else:
            plans.append(TrialPlan(f'{survey.path.name}_c{i:02d}', survey, i, c, int(lo),
                                   int(hi), phase))
    return plans, skipped


def assign_splits(plans, test_every=TEST_EVERY):
    """Every ``test_every``-th trial of the level-sorted list to 'test' (0: none)."""
    order = sorted(range(len(plans)), key=lambda k: (plans[k].contact.level_n, k))
    for rank, k in enumerate(order):
        plans[k].split = 'test' if test_every and len(plans) > 1 and \
            rank % test_every == test_every // 2 else 'train'
    return plans


def _write_trials(survey, plans, root, wrench_topic, reference_topic, storage, labels):
    """Pass 2: one trial bag per plan under ``root/<split>/<name>`` (package topic names)."""
    want = {wrench_topic: topics.WRIST}
    if survey.has_reference:
        want[reference_topic] = topics.REFERENCE
    writers, done = {}, set()
    seen = dict.fromkeys(want)          # the newest stamp read per topic
    last = None                         # the newest kept wrist stamp (dropping the repeats)
    try:
        with bags.open_bag(survey.path, require=(wrench_topic,)) as reader:
            for chunk in reader.chunks(list(want)):
                for topic, tc in chunk.items():
                    s = tc.wrenches()
                    if topic == wrench_topic:
                        keep = _monotonic(s.stamps_ns, last)
                        last = int(s.stamps_ns[keep][-1]) if keep.any() else last
                    else:
                        keep = np.ones(len(s), bool)
                    seen[topic] = int(s.stamps_ns.max())
                    for p in plans:
                        sel = keep & (s.stamps_ns >= p.from_ns) & (s.stamps_ns <= p.to_ns)
                        if p.name in done or not sel.any():
                            continue
                        w = writers.get(p.name)
                        if w is None:
                            (root / p.split).mkdir(exist_ok=True)
                            w = writers[p.name] = bags.BagWriter(root / p.split / p.name,
                                                                 storage)
                            w.write_metadata(_trial_metadata(p, wrench_topic, reference_topic,
                                                             labels),
                                             int(s.log_times_ns[np.flatnonzero(sel)[0]]))
                        w.write_series({want[topic]: bags.WrenchSeries(
                            s.stamps_ns[sel], s.values[sel], s.frame_id,
                            log_ns=s.log_times_ns[sel])})
                for p in plans:     # complete once every topic has passed its end
                    if p.name in writers and all(v is not None and v > p.to_ns
                                                 for v in seen.values()):
                        writers.pop(p.name).close()
                        done.add(p.name)
        for name in list(writers):
            writers.pop(name).close()
    except BaseException:
        for w in writers.values():
            w.abort()
        raise
    return [{'name': p.name, 'path': f'{p.split}/{p.name}', 'split': p.split,
             'metadata': _trial_metadata(p, wrench_topic, reference_topic, labels)}
            for p in plans]


def _trial_metadata(p, wrench_topic, reference_topic, labels):
    c = p.contact
    return {'kind': 'recorded', 'source_bag': str(p.survey.path), 'contact_index': p.index,
            'contact_start_ns': c.start_ns, 'contact_end_ns': c.end_ns,
            'contact_phase_ns': list(p.phase_ns), 'level_n': round(c.level_n, 4),
            'air_before_n': round(c.air_before_n, 4), 'air_after_n': round(c.air_after_n, 4),
            'span_ns': [p.from_ns, p.to_ns], 'split': p.split,
            'source_topics': {'wrench': wrench_topic,
                              'reference': reference_topic if p.survey.has_reference
                              else None},
            'labels': labels, 'sample_rate_hz': round(p.survey.rate_hz, 3),
            'z_command_mm': None}


def plot_survey(survey, plans, skipped, path):
    """The force trace with the detected contacts (PNG at ``path``)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ts, lv = survey.detection.trace
    t = (ts - survey.start_ns) / 1e9
    fig, ax = plt.subplots(figsize=(12, 4))
    ax.plot(t, lv, lw=0.6, color='k', label='force.z level (below the model\'s band)')
    by_index = {p.index: p for p in plans}
    for i, c in enumerate(survey.contacts):
        a, b = (c.start_ns - survey.start_ns) / 1e9, (c.end_ns - survey.start_ns) / 1e9
        p = by_index.get(i)
        ax.axvspan(a, b, color='tab:orange', alpha=0.25, lw=0)
        if p is not None:
            pa, pb = ((x - survey.start_ns) / 1e9 for x in p.phase_ns)
            ax.axvspan(pa, pb, color='tab:green' if p.split == 'train' else 'tab:blue',
                       alpha=0.25, lw=0)
        ax.text((a + b) / 2, float(np.max(lv)),
                f'{i}: {c.level_n:.2f} N' + ('' if p else ' (skipped)'), ha='center',
                va='bottom', fontsize=7)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('force.z [N]')
    ax.set_title(f'{survey.path.name}: {len(survey.contacts)} contacts ({len(plans)} trials, '
                 f'{len(skipped)} skipped), {survey.rate_hz:.0f} Hz, noise '
                 f'{survey.detection.sigma_n * 1e3:.0f} mN; orange contact, green/blue '
                 'train/test phase', fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)      # inside the dataset's temporary directory
    plt.close(fig)


def survey_text(s, plans, skipped):
    """What was found in one bag, for people."""
    lines = [f'{s.path}: {s.storage}, {s.samples} samples at {s.rate_hz:.1f} Hz over '
             f'{s.duration_s:.1f} s, {len(s.gaps)} gaps'
             + (f' (longest {max(b - a for a, b in s.gaps) / 1e6:.0f} ms)' if s.gaps else '')
             + f', {s.dropped} repeated/older stamps dropped; noise {s.detection.sigma_n:.4f} '
             f'N; {len(s.contacts)} contacts, {len(plans)} trials'
             + (f' ({sum(p.split == "test" for p in plans)} test)' if plans else '')]
    by_index = {p.index: p for p in plans}
    why = dict(skipped)
    for i, c in enumerate(s.contacts):
        p = by_index.get(i)
        lines.append(f'  contact {i}: {(c.start_ns - s.start_ns) / 1e9:7.2f} s, '
                     f'{c.duration_s:6.2f} s long, {c.level_n:5.2f} N above the air '
                     f'({c.air_before_n:+.3f} N before, {c.air_after_n:+.3f} after) -> '
                     + (f'{p.split} trial {p.name}' if p else f'skipped: {why[i]}'))
    return '\n'.join(lines)


def build_dataset(bag_paths, out, wrench_topic=topics.WRIST, reference_topic=topics.REFERENCE,
                  labels=LABELS[0], model_path=None, storage='mcap', overwrite=False,
                  test_every=TEST_EVERY, saturation_n=None, log=None, report=None):
    """Build the dataset directory ``out`` from recorded bags (module docstring); returns the
    manifest dict. Raises :class:`InputError`/:class:`BagError` naming the bag for what cannot
    serve; nothing is left at ``out`` then. Progress goes to ``log`` (default stderr); what was
    found per bag and written, once the dataset is in place, to ``report`` (default ``log``)."""
    from grinding_force_estimator.estimator.model_file import load_model, shipped_model_path
    from grinding_force_estimator.estimator.pipeline import PipelineConfig
    log = log or sys.stderr
    report = report or log
    if labels not in LABELS:
        raise InputError(f'labels={labels!r}: expected one of {LABELS}')
    if not bag_paths:
        raise InputError('no bags given')
    out = Path(out)
    if out.exists() and not (overwrite and (out / 'manifest.json').is_file()):
        raise GfeError(f'{out} exists' + ('' if not overwrite else
                                          ' and is not a dataset (no manifest.json)')
                       + '; refusing to replace it' + ('' if overwrite else
                                                       ' (--overwrite replaces a dataset)'))
    if not out.parent.is_dir():
        raise GfeError(f'{out}: parent directory {out.parent} does not exist')
    names = [Path(b).name for b in bag_paths]
    if len(set(names)) != len(names):
        twins = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f'bags with the same name {twins}: their trials would collide')
    est = load_model(model_path or shipped_model_path())
    pc = PipelineConfig(sample_rate_hz=est.sample_rate_hz)
    sat = pc.saturation_n if saturation_n is None else float(saturation_n)
    clip = est.feature_config.hop       # a flat top longer than one STFT hop
    window_s = est.feature_config.window / est.sample_rate_hz
    surveys = []
    for b in bag_paths:
        s = survey_bag(b, wrench_topic, reference_topic, est, labels, pc.max_gap, sat, clip)
        plans, skipped = plan_trials(s, window_s)
        surveys.append((s, plans, skipped))
    plans_all = assign_splits([p for _, ps, _ in surveys for p in ps], test_every)
    if not plans_all:
        raise InputError('no contact long enough for a trial in ' + ', '.join(map(str,
                                                                               bag_paths)))
    entries = []
    with atomic.replacing(out) as tmp:
        tmp.mkdir()
        (tmp / 'plots').mkdir()
        for s, plans, skipped in surveys:
            print(f'gfe dataset: writing the {len(plans)} trials of {s.path}', file=log,
                  flush=True)
            entries += _write_trials(s, plans, tmp, wrench_topic, reference_topic, storage,
                                     labels)
            plot_survey(s, plans, skipped, tmp / 'plots' / f'{s.path.name}.png')
        manifest = {'format': FORMAT, 'dataset': 'recorded', 'settings': {
            'source': 'gfe dataset', 'bags': [str(Path(b).resolve()) for b in bag_paths],
            'source_topics': {'wrench': wrench_topic, 'reference': reference_topic},
            'topics': {'wrench': topics.WRIST, 'reference': topics.REFERENCE},
            'labels': labels, 'sample_rate_hz': est.sample_rate_hz, 'test_every': test_every,
            'storage': storage, 'detection': {'false_alarm': C.FALSE_ALARM,
                                              'window_s': window_s}},
            'trials': entries}
        atomic.write_text(tmp / 'manifest.json', json.dumps(manifest, indent=1) + '\n')
    n_test = sum(e['split'] == 'test' for e in entries)
    for s, plans, skipped in surveys:
        print(survey_text(s, plans, skipped), file=report)
    print(f'gfe dataset: wrote {out}: {len(entries)} trials ({len(entries) - n_test} train, '
          f'{n_test} test) from {len(bag_paths)} bags, labels {labels}', file=report,
          flush=True)
    return manifest
