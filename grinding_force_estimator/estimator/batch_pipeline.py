"""The force_estimator node's pipeline over arrays, a chunk at a time: what replay runs.

:class:`BatchPipeline` gives, for a stream of wrench samples fed in chunks of any size, what
feeding :meth:`~estimator.pipeline.EstimatorPipeline.step` sample by sample gives
(the node's path, which stays the per-sample implementation): for every input sample the same
output or none, the same self-diagnosis reason (:data:`~estimator.pipeline.
REASONS`) and the same counters; the values agree to rounding (below 1e-12 N, tested).

How it stays equal: every rule is the per-sample pipeline's own object, run through its
vectorised method (:meth:`InputGuard.check_many`, :meth:`SilenceCheck.check_many`,
:meth:`RateCheck.update_many`, :meth:`SaturationCheck.check_many`,
:meth:`ValidityMonitor.lateral_many` and :meth:`ValidityMonitor.reasons_many`, each tested
equal to its per-sample method); this module only cuts the input:

* Segments: accepted samples between two resets (a reset, a silence or the first sample
  starts one); at a segment start the policy objects are reset as
  :meth:`EstimatorPipeline.reset` resets them.
* Saturated samples stay out of every state, as in the node: the low-passes and the window
  run over the clean samples of a segment, the saturated ones take the state before them.
* Low-passes (force.z, the pass-through axes, the lateral force of the validity monitor, the
  fused estimator's slow low-pass): :meth:`LowPassFilter.update_many`, bit-identical to
  :meth:`LowPassFilter.update` (tested).
* The window models: the features of every window are bit-identical to the stream's
  (:func:`~grinding_force_estimator.estimator.features.features_of_signal`); the network runs on
  batches of :data:`BATCH` windows counted from the segment's first window, so a batch is the
  same batch whatever the chunking. A one-window product (the node) and a batch product round
  differently in the BLAS: that is the only difference (< 1e-12 N). Windows of an open
  segment that do not fill a batch wait for the next chunk; the samples after them too.
* The fused estimator's bias observer is sequential: a plain loop over floats through the
  same :class:`~grinding_force_estimator.estimator.fusion.BiasObserver`.

Output is bit for bit the same whatever the chunk size (tested across chunk boundaries and
gaps), because nothing depends on where a chunk ends.
"""

import time

import numpy as np

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.diagnosis import dominant_bands
from grinding_force_estimator.estimator.features import features_of_signal
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.estimator.fusion_config import ms_source
from grinding_force_estimator.estimator.input_rules import SaturationCheck
from grinding_force_estimator.estimator.pipeline import REASONS, EstimatorPipeline, \
    PipelineConfig

#: Windows per network batch, counted from each segment's first window (batches of 32-128
#: windows measured 2x faster per window than 256-4096 here: their activations stay in cache).
BATCH = 128
#: Windows per features chunk (a multiple of :data:`BATCH`): each chunk recomputes the
#: interior frames it shares with its neighbour, so longer chunks cost less per window.
FEATURE_CHUNK = 2048
_R = {name: i for i, name in enumerate(REASONS)}
#: the five other axes (fx, fy, tx, ty, tz) among the six
_OTHERS = [0, 1, 3, 4, 5]


def _spread(clean_values, clean, carry):
    """Rows ``[shape=(n, ...)]``: ``clean_values`` at the ``clean`` rows, each other row the
    value of the last clean row before it (``carry`` before the first)."""
    n = clean.size
    full = np.empty((n,) + clean_values.shape[1:])
    full[clean] = clean_values
    last = np.maximum.accumulate(np.where(clean, np.arange(n), -1))
    full = full[np.maximum(last, 0)]
    full[last < 0] = carry
    return full


class _Segment:
    """State of the open segment (accepted samples since the last reset)."""

    def __init__(self):
        self.k = 0                 # clean samples in the segment (the state's samples)
        self.j_done = 0            # windows whose estimate is known
        self.fz = np.empty(0)      # clean force.z of the state samples k >= j_done
        self.count = 0             # outputs since the reset (decimation)
        self.pend = None           # stage-2 arrays of the samples not yet finalised
        self.source = None         # the last scheduled window finalised: (q, ms, band)


class BatchPipeline:
    """:meth:`feed` chunks of samples, :meth:`finish` at the end; see the module docstring.

    ``config``: a :class:`PipelineConfig` (default: the node's defaults at the model's rate).
    ``workers``: threads for the features (as :func:`features_of_signal`); ``pool``: a
    :func:`window_pool` (a second process for long stretches of windows);
    ``record_reasons``: keep every accepted sample's reason (:meth:`reasons`);
    ``record_estimates``: keep the stream's raw estimate of every accepted sample
    (:meth:`take_estimates`: what :meth:`EstimatorStream.push` returns, NaN in the warm-up of
    a window model and for a saturated sample; the evaluation reads it). After any call the
    counters equal :class:`EstimatorPipeline`'s after the same samples: :attr:`guard` (an
    :class:`InputGuard`), :attr:`outputs`, :attr:`invalid`, :attr:`saturated`,
    :attr:`saturation_events`, :attr:`silences`, :attr:`reason_counts`,
    :attr:`rate_mismatches`, :attr:`ready`.

    The policy objects are :class:`EstimatorPipeline`'s own (guard, silence, rate,
    saturation and validity checks, the bias observer), run through their vectorised methods;
    this class only cuts the input into segments and network batches.
    """

    def __init__(self, estimator, config=None, workers=1, record_reasons=False, pool=None,
                 record_estimates=False):
        config = config or PipelineConfig(sample_rate_hz=estimator.sample_rate_hz)
        ref = EstimatorPipeline(estimator, config)      # validates; holds the policy
        self.estimator, self.config, self.workers = estimator, config, workers
        self.guard, self._silence, self._rate = ref.guard, ref.silence, ref.rate
        self._sat, self._monitor = ref.saturation, ref.monitor
        self.plausibility_n = ref.plausibility_n
        fs = config.sample_rate_hz
        self._f_lp = LowPassFilter(ref.stream.lowpass_cutoff_hz, fs)
        self._f_others = [LowPassFilter(config.lowpass_cutoff_hz, fs) for _ in _OTHERS]
        self._observer = ref.stream.observer
        self._f_slow = None
        if self._observer is not None:
            c = estimator.fusion
            self._f_slow = LowPassFilter(c.slow_cutoff_hz, c.sample_rate_hz)
        self._dominant = estimator.kind != 'lpf' and \
            estimator.feature_config.representation == 'ms'
        self._window = None if estimator.kind == 'lpf' else ref.window
        #: the fused estimator's MS schedule (FusionConfig.ms_every; 1: every sample)
        self._every = estimator.fusion.ms_every if self._observer is not None else 1
        self._delay = estimator.fusion.ms_delay if self._observer is not None else 0
        self._others_last = np.zeros(len(_OTHERS))     # EstimatorPipeline.others (held)
        self.outputs = self.invalid = 0
        self.reason_counts = dict.fromkeys(REASONS, 0)
        #: published outputs that are the model's valid estimate
        self.estimates = 0
        #: published outputs that are the model's estimate although invalid
        #: (``invalid_output='estimate'``)
        self.invalid_estimates = 0
        #: the reasons of the published low-pass fallback outputs (warm-up included)
        self.fallback_reasons = dict.fromkeys(REASONS, 0)
        self._fed = 0
        self._silence_pending = False
        self._seg = None
        self._record = [] if record_reasons else None
        self._estimates = [] if record_estimates else None
        self._pool = pool
        self._t_end = None          # when the last pooled stretch of windows was done [s]
        self._t_window = 0.0        # seconds per window here, measured

    # ----- public ------------------------------------------------------------------------
    @property
    def silences(self):
        """Silences on the arrival clock."""
        return self._silence.silences

    @property
    def saturated(self):
        """Saturated input samples."""
        return self._sat.samples

    @property
    def saturation_events(self):
        """Transitions into saturation."""
        return self._sat.events

    @property
    def rate_mismatches(self):
        """Transitions into a rate mismatch."""
        return self._rate.mismatches

    @property
    def ready(self):
        """True once the window is full after the last start or reset (the node's
        ``ready``)."""
        seg = self._seg
        if seg is None or self._silence_pending:
            return False
        return seg.k > 0 if self._window is None else seg.k >= self._window

    def counters(self):
        """The counters as a dict (guard counters prefixed ``guard_``)."""
        out = {f'guard_{k}': v for k, v in self.guard.counters().items()}
        out.update(outputs=self.outputs, invalid=self.invalid, saturated=self.saturated,
                   saturation_events=self.saturation_events, silences=self.silences,
                   rate_mismatches=self.rate_mismatches, ready=self.ready,
                   reasons=dict(self.reason_counts))
        return out

    def reasons(self):
        """``(index, reasons)`` of every accepted sample finalised so far (with
        ``record_reasons``): input indices and their reason names (:data:`REASONS`)."""
        if not self._record:
            return np.empty(0, np.int64), np.empty(0, dtype=object)
        idx = np.concatenate([i for i, _ in self._record])
        codes = np.concatenate([r for _, r in self._record])
        return idx, np.asarray(REASONS, dtype=object)[codes]

    def take_estimates(self):
        """``(index, estimate [N])`` of the accepted samples finalised since the last call
        (with ``record_estimates``); the record is emptied."""
        rec, self._estimates = self._estimates, []
        if not rec:
            return np.empty(0, np.int64), np.empty(0)
        return np.concatenate([i for i, _ in rec]), np.concatenate([e for _, e in rec])

    def feed(self, stamps_ns, values, frame_id, arrival_ns=None):
        """One chunk: ``stamps_ns`` int ``[shape=(n,)]`` [ns], ``values`` ``[shape=(n, 6)]``
        (fx, fy, fz [N], tx, ty, tz [N m]), ``frame_id`` one str or one per sample,
        ``arrival_ns`` the arrival clock [ns] per sample (a bag's log times; None: no
        silence check). Returns ``(index, out)`` of the samples finalised now: ``index`` int64
        ``[shape=(m,)]`` counts every sample fed so far from 0, ``out`` ``[shape=(m, 6)]`` the
        published wrench (force.z the output [N])."""
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        values = np.asarray(values, dtype=np.float64)
        n = stamps.shape[0]
        if stamps.ndim != 1 or values.shape != (n, 6):
            raise InputError(f'stamps {stamps.shape} and values {values.shape}: expected (n,) '
                             'and (n, 6)')
        if arrival_ns is not None:
            arrival_ns = np.asarray(arrival_ns, dtype=np.int64)
            if arrival_ns.shape != (n,):
                raise InputError(f'arrival_ns shape {arrival_ns.shape}: expected ({n},)')
        out = []
        acc, starts = self._guard(stamps, values, frame_id, arrival_ns)
        base = self._fed
        self._fed += n
        if acc.size:
            cut = np.flatnonzero(starts).tolist()
            bounds = sorted(set([0] + cut + [acc.size]))
            for a, b in zip(bounds[:-1], bounds[1:]):
                if starts[a]:
                    self._close(out)
                    self._start_segment()
                sel = acc[a:b]
                self._extend(sel + base, stamps[sel], values[sel], out)
        return self._collect(out)

    def finish(self):
        """Finalise the samples still waiting for their network batch; returns ``(index,
        out)`` like :meth:`feed`."""
        out = []
        self._close(out)
        return self._collect(out)

    # ----- stage 1: silence and the input guard: where the segments start -------------------
    def _guard(self, stamps, values, frame_id, arrival):
        """Accepted sample indices (into the chunk) and whether each starts a segment."""
        n = stamps.shape[0]
        finite = np.isfinite(values).all(axis=1)
        silent = np.zeros(n, bool) if arrival is None else self._silence.check_many(arrival)
        frames = frame_id if isinstance(frame_id, str) else list(frame_id)
        if not isinstance(frames, str) and len(frames) != n:
            raise InputError(f'{len(frames)} frame ids for {n} samples')
        acc, reset = self.guard.check_many(stamps, frames, finite)
        # a silence resets before its sample is checked, dropped or not
        cum = np.cumsum(silent)
        before = np.concatenate([[0], cum[acc[:-1]]]) if acc.size else cum[:0]
        sil = (cum[acc] - before) > 0 if acc.size else reset
        if acc.size and self._silence_pending:
            sil[0] = True
        starts = reset | sil
        if acc.size and self._seg is None:
            starts[0] = True        # the first sample ever starts the first segment
        if acc.size:
            self._silence_pending = bool(cum[-1] > cum[acc[-1]])
        elif n and cum[-1] > 0:
            self._silence_pending = True
        return acc, starts

    def _start_segment(self):
        """A reset (EstimatorPipeline.reset): the policy state of a new segment."""
        self._seg = _Segment()
        self._rate.reset()
        self._sat.reset()
        self._monitor.reset()
        for f in [self._f_lp, self._f_slow] + self._f_others:
            if f is not None:
                f.reset()

    # ----- stage 2: per-sample arrays of a segment piece --------------------------------------
    def _extend(self, idx, stamps, values, out):
        seg = self._seg
        codes = self._sat.check_many(values)
        clean = codes != SaturationCheck.SATURATED
        vc = values[clean]
        fz = vc[:, 2]
        p = {'idx': idx, 'values': values, 'k': seg.k + np.cumsum(clean) - 1, 'clean': clean,
             'held': codes == SaturationCheck.HELD}
        y = self._f_lp.y
        p['lp'] = _spread(self._f_lp.update_many(fz), clean, np.nan if y is None else y)
        if self._f_slow is not None:
            p['slow'] = _spread(self._f_slow.update_many(fz), clean, np.nan)
        p['lat'] = _spread(self._monitor.lateral_many(vc[:, 0], vc[:, 1]), clean, np.nan)
        if self.config.passthrough == 'lowpass':
            oc = np.column_stack([f.update_many(vc[:, col])
                                  for f, col in zip(self._f_others, _OTHERS)])
        else:
            oc = vc[:, _OTHERS]
        p['others'] = _spread(oc, clean, self._others_last)
        if idx.size:
            self._others_last = p['others'][-1].copy()
        p['mismatch'] = self._rate.update_many(stamps)
        p['ms'] = np.full(idx.size, np.nan)
        p['dom'] = np.full(idx.size, -1, np.int64)
        seg.k += int(clean.sum())
        if seg.pend is None:
            seg.pend = p
        else:
            seg.pend = {key: np.concatenate([seg.pend[key], p[key]]) for key in p}
        if self._window is not None:
            seg.fz = np.concatenate([seg.fz, fz])
            avail = seg.k - (self._window - 1) - seg.j_done
            self._windows(seg, avail // BATCH * BATCH if avail > 0 else 0)
        self._finalise(seg, out, final=False)

    # ----- stage 3: the network over aligned batches ------------------------------------------
    def _windows(self, seg, count):
        """Estimates of windows ``j_done .. j_done + count - 1`` into the pending samples."""
        if count <= 0:
            return
        w = self._window
        j0 = seg.j_done
        sig = seg.fz[:count + w - 1]
        dominant = self._dominant
        if self._pool is not None and count >= 2 * FEATURE_CHUNK:
            # the later part in the worker process, the first here; split at a batch
            # boundary, so the batches are the same as in one piece. This process also does
            # everything else (reading, the pipeline, writing) while the worker waits, so the
            # worker takes the larger share: half of the windows plus half of that serial
            # time, measured on the previous chunks
            t0 = time.perf_counter()
            serial = t0 - self._t_end if self._t_end is not None else 0.0
            share = 0.5
            if self._t_window > 0:
                share = min(0.8, 0.5 + serial / (2.0 * self._t_window * count))
            split = int(count * (1.0 - share)) // BATCH * BATCH
            remote = self._pool.submit(_worker_windows, sig[split:], dominant)
            local = window_estimates(self.estimator, sig[:split + w - 1], dominant)
            t1 = time.perf_counter()
            res = np.concatenate([local, remote.result()])
            if split:
                self._t_window = (t1 - t0) / split
            self._t_end = time.perf_counter()
        else:
            res = window_estimates(self.estimator, sig, dominant, self.workers)
        pend = seg.pend
        clean_rows = np.flatnonzero(pend['clean'])       # their k: consecutive
        rows = clean_rows[np.arange(count) + (w - 1) + j0 - pend['k'][clean_rows[0]]]
        pend['ms'][rows] = res[:, 0]
        if dominant:
            pend['dom'][rows] = res[:, 1].astype(np.int64)
        seg.j_done = j0 + count
        seg.fz = seg.fz[count:]

    def _close(self, out):
        seg = self._seg
        if seg is None or seg.pend is None:
            return
        if self._window is not None:
            self._windows(seg, seg.k - (self._window - 1) - seg.j_done)
        self._finalise(seg, out, final=True)

    # ----- stage 4: estimates, reasons, outputs -------------------------------------------
    def _finalise(self, seg, out, final):
        p = seg.pend
        if p is None:
            return
        w = self._window
        if final or w is None:
            n = p['k'].size
        else:
            n = int(np.searchsorted(p['k'], w - 1 + seg.j_done))
        if n == 0:
            return
        cur = {key: v[:n] for key, v in p.items()}
        seg.pend = {key: v[n:] for key, v in p.items()} if n < p['k'].size else None
        k, lp, clean = cur['k'], cur['lp'], cur['clean']
        full = clean if w is None else clean & (k >= w - 1)     # the stream's window_full
        ms = np.where(cur['held'], np.nan, cur['ms'])          # no MS over a splice
        band = np.where(np.isnan(ms), -1, cur['dom'])
        if self._every > 1 or self._delay:
            ms, band = self._held(seg, cur, ms, band)
        dev = None
        if self._observer is not None:
            est, bias, raw = self._fused(cur, full, ms)
            fb = lp - bias
            dev = np.abs(ms - (lp - raw))
        elif w is None:                      # the low-pass: its output is the estimate
            fb = lp - 0.0
            est = np.where(clean, fb, np.nan)
        else:
            est = ms
            fb = lp - 0.0
            dev = np.abs(ms - (lp - 0.0))
        reason = np.full(n, _R['saturated'], np.int64)
        reason[clean] = self._monitor.reasons_many(
            np.where(full, est, np.nan)[clean], band[clean], cur['lat'][clean],
            np.full(n, np.nan)[clean] if dev is None else dev[clean], self.plausibility_n)
        reason[cur['held']] = _R['saturated']
        reason[cur['mismatch']] = _R['rate_mismatch']
        if self._estimates is not None:
            self._estimates.append((cur['idx'], est.copy()))
        if self._record is not None:
            self._record.append((cur['idx'], reason))
        rc = np.bincount(reason, minlength=len(REASONS))
        for i, name in enumerate(REASONS):
            self.reason_counts[name] += int(rc[i])
        cfg = self.config
        ok = reason == _R['ok']
        warm = reason == _R['warming_up']
        bad = ~ok & ~warm
        self.invalid += int(bad.sum())
        value = np.where(ok, est, fb)
        has = ok.copy()
        if cfg.warmup == 'lowpass':
            has |= warm
        mode = cfg.invalid_output
        use_est = np.zeros(n, bool)
        if mode != 'none':
            has |= bad
        if mode == 'estimate':          # never at a wrong rate or saturated (the fallback)
            use_est = bad & (reason != _R['rate_mismatch']) & (reason != _R['saturated'])
            value = np.where(use_est, est, value)
        has &= ~np.isnan(value)
        # decimation: every k-th output since the reset, the first one included
        order = np.cumsum(has) - 1 + seg.count
        seg.count += int(has.sum())
        pub = has & (order % cfg.decimation == 0)
        self.outputs += int(pub.sum())
        fallback = pub & ~ok & ~use_est
        self.invalid_estimates += int((pub & use_est).sum())
        rp = np.bincount(reason[fallback], minlength=len(REASONS))
        for i, name in enumerate(REASONS):
            self.fallback_reasons[name] += int(rp[i])
        self.estimates += int((pub & ok).sum())
        sel = np.flatnonzero(pub)
        vals = cur['values'][sel].copy()
        s = cfg.saturation_n
        vals[:, 2] = np.clip(value[sel], -s, s)
        held = np.ones(sel.size, bool) if cfg.passthrough == 'lowpass' else ~clean[sel]
        vals[np.ix_(np.flatnonzero(held), _OTHERS)] = cur['others'][sel[held]]
        out.append((cur['idx'][sel], vals, ok[sel]))

    def _held(self, seg, cur, ms, band):
        """The MS estimate and dominant band each sample holds on the ``ms_every`` schedule
        (:meth:`EstimatorStream._scheduled`): those of window ``ms_source(q)`` (``q``: clean
        samples since the window was full), none where that window or this sample's own
        holds a splice. ``ms``, ``band``: per window, at its last sample's row (NaN / -1 over
        a splice)."""
        q = cur['k'] - (self._window - 1)
        rows = np.flatnonzero(cur['clean'] & (q >= 0))
        qr = q[rows]
        is_src = qr % self._every == 0
        src_q, src_ms, src_band = qr[is_src], ms[rows][is_src], band[rows][is_src]
        if seg.source is not None:          # the last one of the earlier pieces
            sq, sm, sb = seg.source
            src_q, src_ms = np.append(sq, src_q), np.append(sm, src_ms)
            src_band = np.append(sb, src_band)
        if src_q.size:
            seg.source = (src_q[-1], src_ms[-1], src_band[-1])
        src = ms_source(qr, self._every, self._delay)
        out_ms, out_band = np.full(ms.size, np.nan), np.full(ms.size, -1, np.int64)
        has = src >= 0
        pos = np.searchsorted(src_q, src[has])
        out_ms[rows[has]] = src_ms[pos]
        out_band[rows[has]] = src_band[pos]
        out_ms[cur['held']] = np.nan        # this sample's window holds a splice
        out_band[cur['held']] = -1
        return out_ms, out_band

    def _fused(self, cur, full, ms):
        """The bias observer over the clean samples (a plain loop): estimate (NaN for a
        saturated sample), applied and raw bias."""
        obs = self._observer
        n = cur['k'].size
        est, bias, raw = np.full(n, np.nan), np.empty(n), np.empty(n)
        upd = obs.update
        rows = zip(cur['clean'].tolist(), (cur['k'] == 0).tolist(), cur['lp'].tolist(),
                   cur['slow'].tolist(), np.where(full, ms, np.nan).tolist())
        for i, (c, st, a, s, m) in enumerate(rows):
            if c:
                if st:
                    obs.restart()
                est[i] = upd(a, s, None if m != m else m)
            bias[i] = obs.bias
            raw[i] = obs.raw_bias
        return est, bias, raw

    def _collect(self, out):
        """``(index, values)`` of the outputs; :attr:`last_valid` says which are the model's
        valid estimate (the others the fallback, or an invalid estimate)."""
        if not out:
            self.last_valid = np.empty(0, bool)
            return np.empty(0, np.int64), np.empty((0, 6))
        self.last_valid = np.concatenate([k for _, _, k in out])
        return np.concatenate([i for i, _, _ in out]), np.concatenate([v for _, v, _ in out])


def window_estimates(estimator, signal, dominant, workers=1):
    """``[shape=(m, 2)]`` for the ``m`` windows of ``signal`` (force.z [N], its first window
    starting at a multiple of :data:`BATCH` windows from its segment's first): the network's
    estimate [N] and (``dominant``) the kept mel band with the most mean log energy (the
    validity monitor's frequency check), in batches of :data:`BATCH` windows."""
    def apply(feats):       # chunks start at multiples of BATCH windows
        res = np.zeros((feats.shape[0], 2))
        for b in range(0, feats.shape[0], BATCH):
            part = feats[b:b + BATCH]
            res[b:b + BATCH, 0] = estimator.predict_features(part)
            if dominant:
                res[b:b + BATCH, 1] = dominant_bands(part)
        return res

    return features_of_signal(signal, estimator.feature_config, dtype=np.float64,
                              chunk=FEATURE_CHUNK, workers=workers, apply=apply)


_WORKER = {}


def _worker_init(model_path):
    from grinding_force_estimator.estimator.model_file import load_model
    _WORKER['estimator'] = load_model(model_path)


def _worker_windows(signal, dominant):
    return window_estimates(_WORKER['estimator'], signal, dominant)


def window_pool(model_path):
    """A worker process for :class:`BatchPipeline` (``pool=``): it loads the model file
    itself and computes half of every long stretch of windows, so that the features and the
    network (numpy calls too small to run in parallel threads) use a second core. Close it
    with ``shutdown()``."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    return ProcessPoolExecutor(1, mp_context=multiprocessing.get_context('spawn'),
                               initializer=_worker_init, initargs=(str(model_path),))


def run(estimator, stamps_ns, values, frame_id='ft_sensor', config=None, log_ns=None,
        chunk=None, workers=1, record_reasons=False):
    """The node's output for a whole series (:class:`BatchPipeline` fed ``chunk`` samples at a
    time; None: all at once). Returns ``(index, out, pipeline)``."""
    pipe = BatchPipeline(estimator, config, workers=workers, record_reasons=record_reasons)
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    n = stamps.shape[0]
    step = n if not chunk else int(chunk)
    parts = []
    frames = frame_id if isinstance(frame_id, str) else list(frame_id)
    for s in range(0, n, max(step, 1)):
        e = s + step
        parts.append(pipe.feed(stamps[s:e], values[s:e],
                               frames if isinstance(frames, str) else frames[s:e],
                               None if log_ns is None else np.asarray(log_ns)[s:e]))
    parts.append(pipe.finish())
    idx = np.concatenate([i for i, _ in parts])
    out = np.concatenate([v for _, v in parts])
    return idx, out, pipe
