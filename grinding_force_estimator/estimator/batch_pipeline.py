"""The force_estimator node's pipeline over arrays, a chunk at a time: what replay runs.

:class:`BatchPipeline` gives, for a stream of wrench samples fed in chunks of any size, what
feeding :meth:`~estimator.pipeline.EstimatorPipeline.step` sample by sample gives
(the node's path, which stays the per-sample implementation): for every input sample the same
output or none, the same self-diagnosis reason (:data:`~estimator.pipeline.
REASONS`) and the same counters; the values agree to rounding (below 1e-12 N, tested).

How it stays equal, policy by policy:

* Input guard and silence: the arrival gaps and, for stamps that only increase, the gaps,
  frame changes and missing samples are computed with numpy; a chunk with a repeated or
  older stamp runs the very :class:`~estimator.pipeline.InputGuard` sample by
  sample. Accepted samples between two resets form a *segment* (a reset, a silence or the
  first sample starts one).
* Low-passes (force.z, the pass-through axes, the lateral force of the validity monitor, the
  fused estimator's slow low-pass): :meth:`LowPassFilter.filter` continued from the last
  output, which is bit-identical to :meth:`LowPassFilter.update` (tested).
* Rate check: the on-rate intervals of the last second as a sliding count per segment; a
  reset clears the mismatch flag, as :meth:`~estimator.pipeline.RateCheck.reset`
  does.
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

import math
import time

import numpy as np

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.features import band_edges_hz, features_of_signal
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.estimator.pipeline import REASONS, EstimatorPipeline, InputGuard, \
    PipelineConfig

#: Windows per network batch, counted from each segment's first window (batches of 32-128
#: windows measured 2x faster per window than 256-4096 here: their activations stay in cache).
BATCH = 128
#: Windows per features chunk (a multiple of :data:`BATCH`): each chunk recomputes the
#: interior frames it shares with its neighbour, so longer chunks cost less per window.
FEATURE_CHUNK = 2048
_R = {name: i for i, name in enumerate(REASONS)}
_GUARD_COUNTERS = ('accepted', 'resets', 'gaps', 'jumps_back', 'frame_changes', 'nonfinite',
                   'out_of_order', 'missing')


def _lowpass(f, x, y_prev):
    """``f.update`` over ``x`` from the output ``y_prev`` (None: seeded with ``x[0]``) as one
    :meth:`LowPassFilter.filter` call; returns ``(y, last)``."""
    if x.size == 0:
        return x.copy(), y_prev
    if y_prev is None:
        y = np.empty_like(x)
        y[0] = x[0]
        if x.size > 1:
            y[1:] = LowPassFilter(f.cutoff_hz, f.sample_rate_hz, initial=x[0]).filter(x[1:])
    else:
        y = LowPassFilter(f.cutoff_hz, f.sample_rate_hz, initial=y_prev).filter(x)
    return y, float(y[-1])


class _Segment:
    """State of the open segment (accepted samples since the last reset)."""

    def __init__(self):
        self.k = 0                 # samples in the segment
        self.j_done = 0            # windows whose estimate is known
        self.fz = np.empty(0)      # force.z of samples k >= j_done
        self.lp = self.slow = self.lat = None
        self.others = [None] * 5
        self.on = np.empty(0, bool)    # on-rate flags of the last intervals (<= rate window)
        self.prev_stamp = None
        self.count = 0             # outputs since the reset (decimation)
        self.pend = None           # stage-2 arrays of the samples not yet finalised


class BatchPipeline:
    """:meth:`feed` chunks of samples, :meth:`finish` at the end; see the module docstring.

    ``config``: a :class:`PipelineConfig` (default: the node's defaults at the model's rate).
    ``workers``: threads for the features (as :func:`features_of_signal`); ``pool``: a
    :func:`window_pool` (a second process for long stretches of windows);
    ``record_reasons``: keep every accepted sample's reason (:meth:`reasons`);
    ``record_estimates``: keep the stream's raw estimate of every accepted sample
    (:meth:`take_estimates`: what :meth:`EstimatorStream.push` returns, NaN in the warm-up of
    a window model; the evaluation reads it). After any call the
    counters equal :class:`EstimatorPipeline`'s after the same samples: :attr:`guard` (an
    :class:`InputGuard`), :attr:`outputs`, :attr:`invalid`, :attr:`saturated`,
    :attr:`silences`, :attr:`reason_counts`, :attr:`rate_mismatches`, :attr:`ready`.
    """

    def __init__(self, estimator, config=None, workers=1, record_reasons=False, pool=None,
                 record_estimates=False):
        config = config or PipelineConfig(sample_rate_hz=estimator.sample_rate_hz)
        ref = EstimatorPipeline(estimator, config)      # validates; holds the constants
        self.estimator, self.config, self.workers = estimator, config, workers
        self.guard = ref.guard
        rate = ref.rate
        self._period, self._tol = rate.period_ns, rate._tol_ns
        self._rate_n, self._rate_min = rate._n, rate._min
        self.plausibility_n = ref.plausibility_n
        self._silence_ns = int(round(config.max_silence * 1e9))
        fs = config.sample_rate_hz
        self._f_lp = LowPassFilter(ref.stream.lowpass_cutoff_hz, fs)
        self._f_others = LowPassFilter(config.lowpass_cutoff_hz, fs)
        self._f_lat = LowPassFilter(config.lowpass_cutoff_hz, fs)
        self._observer = ref.stream.observer
        self._f_slow = None
        if self._observer is not None:
            c = estimator.fusion
            self._f_slow = LowPassFilter(c.slow_cutoff_hz, c.sample_rate_hz)
        self._vc = ref.monitor.config
        fc = estimator.feature_config
        self._centres = None
        if estimator.kind != 'lpf' and fc.representation == 'ms':
            self._centres = band_edges_hz(fc)[fc.kept_bands, 1]
        self._window = None if estimator.kind == 'lpf' else fc.window
        self.outputs = self.invalid = self.saturated = self.silences = 0
        self.reason_counts = dict.fromkeys(REASONS, 0)
        #: published outputs that are the model's valid estimate
        self.estimates = 0
        #: published outputs that are the model's estimate although invalid
        #: (``invalid_output='estimate'``)
        self.invalid_estimates = 0
        #: the reasons of the published low-pass fallback outputs (warm-up included)
        self.fallback_reasons = dict.fromkeys(REASONS, 0)
        self.rate_mismatches = 0
        self._mismatch = False
        self._fed = 0
        self._last_arrival = None
        self._silence_pending = False
        self._seg = None
        self._record = [] if record_reasons else None
        self._estimates = [] if record_estimates else None
        self._pool = pool
        self._t_end = None          # when the last pooled stretch of windows was done [s]
        self._t_window = 0.0        # seconds per window here, measured

    # ----- public ------------------------------------------------------------------------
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
        out = {f'guard_{k}': getattr(self.guard, k) for k in _GUARD_COUNTERS}
        out.update(outputs=self.outputs, invalid=self.invalid, saturated=self.saturated,
                   silences=self.silences, rate_mismatches=self.rate_mismatches,
                   ready=self.ready, reasons=dict(self.reason_counts))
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
                    self._seg = _Segment()
                sel = acc[a:b]
                self._extend(sel + base, stamps[sel], values[sel], out)
        return self._collect(out)

    def finish(self):
        """Finalise the samples still waiting for their network batch; returns ``(index,
        out)`` like :meth:`feed`."""
        out = []
        self._close(out)
        return self._collect(out)

    # ----- stage 1: silence and the input guard --------------------------------------------
    def _guard(self, stamps, values, frame_id, arrival):
        """Accepted sample indices (into the chunk) and whether each starts a segment."""
        n = stamps.shape[0]
        g = self.guard
        finite = np.isfinite(values).all(axis=1)
        silent = np.zeros(n, bool)
        if arrival is not None and n:
            prev = np.empty(n, np.int64)
            prev[1:] = arrival[:-1]
            prev[0] = arrival[0] if self._last_arrival is None else self._last_arrival
            silent = arrival - prev > self._silence_ns
            self._last_arrival = int(arrival[-1])
            self.silences += int(silent.sum())
        frames = [frame_id] * n if isinstance(frame_id, str) else list(frame_id)
        if len(frames) != n:
            raise InputError(f'{len(frames)} frame ids for {n} samples')
        fi = np.flatnonzero(finite)
        sf = stamps[fi]
        last = g.last_stamp_ns
        dt = np.diff(sf, prepend=sf[:1] if last is None else np.int64(last)) \
            if fi.size else sf
        regular = fi.size == 0 or (np.all(dt[1:] > 0) and (last is None or dt[0] > 0))
        if regular:
            acc = fi
            reset = np.zeros(fi.size, bool)
            if fi.size:
                gap = dt > g.max_gap_ns
                fr = np.asarray([frames[i] for i in fi.tolist()], dtype=object) \
                    if not isinstance(frame_id, str) else None
                if fr is not None:
                    prevf = np.empty(fi.size, dtype=object)
                    prevf[1:] = fr[:-1]
                    prevf[0] = fr[0] if g.frame_id is None else g.frame_id
                    change = fr != prevf
                    g.frame_id = fr[-1]
                else:
                    change = np.zeros(fi.size, bool)
                    change[0] = g.frame_id is not None and frame_id != g.frame_id
                    g.frame_id = frame_id
                if last is None:
                    gap[0] = change[0] = False
                late = (dt > g._late_ns) & ~gap
                g.missing += int(((dt[late] + g.sample_period_ns // 2)
                                  // g.sample_period_ns - 1).sum())
                reset = gap | change
                g.gaps += int(gap.sum())
                g.frame_changes += int(change.sum())
                g.resets += int(reset.sum())
                g.accepted += int(fi.size)
                g.last_stamp_ns = int(sf[-1])
            g.nonfinite += int(n - fi.size)
        else:           # a repeated or older stamp: the guard itself, sample by sample
            acc_l, reset_l = [], []
            check = g.check
            for i, (s, f, ok) in enumerate(zip(stamps.tolist(), frames, finite.tolist())):
                a = check(s, f, ok)
                if a <= InputGuard.RESET:
                    acc_l.append(i)
                    reset_l.append(a == InputGuard.RESET)
            acc = np.asarray(acc_l, np.int64)
            reset = np.asarray(reset_l, bool)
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

    # ----- stage 2: per-sample arrays of a segment piece --------------------------------------
    def _extend(self, idx, stamps, values, out):
        seg = self._seg
        m = idx.size
        k = seg.k + np.arange(m)
        fz = values[:, 2]
        p = {'idx': idx, 'values': values, 'k': k}
        p['lp'], seg.lp = _lowpass(self._f_lp, fz, seg.lp)
        if self._f_slow is not None:
            p['slow'], seg.slow = _lowpass(self._f_slow, fz, seg.slow)
        hyp = np.fromiter(map(math.hypot, values[:, 0].tolist(), values[:, 1].tolist()),
                          np.float64, m)
        p['lat'], seg.lat = _lowpass(self._f_lat, hyp, seg.lat)
        if self.config.passthrough == 'lowpass':
            oth = np.empty((m, 5))
            for j, col in enumerate((0, 1, 3, 4, 5)):
                oth[:, j], seg.others[j] = _lowpass(self._f_others,
                                                    np.ascontiguousarray(values[:, col]),
                                                    seg.others[j])
            p['others'] = oth
        s = self.config.saturation_n
        p['sat'] = (np.abs(fz) > s) | (np.abs(values[:, 0]) > s) | (np.abs(values[:, 1]) > s)
        p['mismatch'] = self._rate(seg, stamps)
        p['ms'] = np.full(m, np.nan)
        p['dom'] = np.zeros(m, np.int64)
        seg.k += m
        if seg.pend is None:
            seg.pend = p
        else:
            seg.pend = {key: np.concatenate([seg.pend[key], p[key]]) for key in p}
        if self._window is not None:
            seg.fz = np.concatenate([seg.fz, fz])
            avail = seg.k - (self._window - 1) - seg.j_done
            self._windows(seg, avail // BATCH * BATCH if avail > 0 else 0)
        self._finalise(seg, out, final=False)

    def _rate(self, seg, stamps):
        """Rate-mismatch flag per sample (RateCheck.update's result)."""
        m = stamps.size
        flags = np.empty(m, bool)
        if seg.prev_stamp is None:
            flags[0] = False               # a reset: the new stream's rate is not known yet
            dts = np.diff(stamps)
            first = 1
        else:
            dts = np.diff(stamps, prepend=np.int64(seg.prev_stamp))
            first = 0
        seg.prev_stamp = int(stamps[-1])
        on = np.abs(dts - self._period) <= self._tol
        allon = np.concatenate([seg.on, on])
        c = np.concatenate([[0], np.cumsum(allon)])
        pos = seg.on.size + np.arange(on.size) + 1       # intervals so far, incl. this one
        count = np.minimum(pos, self._rate_n)
        on_count = c[pos] - c[pos - count]
        flags[first:] = (count >= self._rate_min) & (2 * on_count < count)
        seg.on = allon[-self._rate_n:]
        prev = np.concatenate([[self._mismatch], flags[:-1]])
        self.rate_mismatches += int((flags & ~prev).sum())
        self._mismatch = bool(flags[-1])
        return flags

    # ----- stage 3: the network over aligned batches ------------------------------------------
    def _windows(self, seg, count):
        """Estimates of windows ``j_done .. j_done + count - 1`` into the pending samples."""
        if count <= 0:
            return
        w = self._window
        j0 = seg.j_done
        sig = seg.fz[:count + w - 1]
        dominant = self._centres is not None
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
        rows = np.arange(count) + (w - 1) + j0 - pend['k'][0]
        pend['ms'][rows] = res[:, 0]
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
        k, lp = cur['k'], cur['lp']
        full = np.ones(n, bool) if w is None else k >= w - 1
        ms = cur['ms']
        if self._observer is not None:
            est, bias, raw = self._fused(cur, full)
            fb = lp - bias
            dev = np.where(full, np.abs(ms - (lp - raw)), np.nan)
        elif w is None:                      # the low-pass: its output is the estimate
            est = lp - 0.0
            fb = est
            dev = None
        else:
            est = ms
            fb = lp - 0.0
            dev = np.where(full, np.abs(ms - (lp - 0.0)), np.nan)
        reason = self._reasons(cur, full, est, dev)
        if self._estimates is not None:
            self._estimates.append((cur['idx'], est.copy()))
        if self._record is not None:
            self._record.append((cur['idx'], reason))
        rc = np.bincount(reason, minlength=len(REASONS))
        for i, name in enumerate(REASONS):
            self.reason_counts[name] += int(rc[i])
        self.saturated += int(cur['sat'].sum())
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
        if mode == 'fallback':
            has |= bad
        elif mode == 'estimate':
            rm = reason == _R['rate_mismatch']
            use_est = bad & ~rm
            value = np.where(use_est, est, value)
            has |= (bad & rm) | (use_est & full if w is not None and self._observer is None
                                 else use_est)
        # decimation: every k-th output since the reset, the first one included
        order = np.cumsum(has) - 1 + seg.count
        seg.count += int(has.sum())
        pub = has & (order % cfg.decimation == 0)
        self.outputs += int(pub.sum())
        fallback = pub & ~ok
        if mode == 'estimate':
            self.invalid_estimates += int((pub & use_est).sum())
            fallback &= ~use_est
        rp = np.bincount(reason[fallback], minlength=len(REASONS))
        for i, name in enumerate(REASONS):
            self.fallback_reasons[name] += int(rp[i])
        self.estimates += int((pub & ok).sum())
        sel = np.flatnonzero(pub)
        vals = cur['values'][sel].copy()
        vals[:, 2] = value[sel]
        if cfg.passthrough == 'lowpass':
            vals[:, [0, 1, 3, 4, 5]] = cur['others'][sel]
        out.append((cur['idx'][sel], vals, ok[sel]))

    def _fused(self, cur, full):
        """The bias observer over the samples (a plain loop): estimate, applied and raw bias."""
        obs = self._observer
        n = cur['k'].size
        est, bias, raw = np.empty(n), np.empty(n), np.empty(n)
        upd = obs.update
        starts = (cur['k'] == 0).tolist()
        ms_l = [None if not f else m for f, m in zip(full.tolist(), cur['ms'].tolist())]
        for i, (a, s, m, st) in enumerate(zip(cur['lp'].tolist(), cur['slow'].tolist(), ms_l,
                                              starts)):
            if st:
                obs.restart()
            est[i] = upd(a, s, m)
            bias[i] = obs.bias
            raw[i] = obs.raw_bias
        return est, bias, raw

    def _reasons(self, cur, full, est, dev):
        """The reason code per sample (ValidityMonitor.update, then saturated, then rate)."""
        c = self._vc
        n = full.size
        reason = np.full(n, _R['ok'], np.int64)
        decided = ~full
        reason[decided] = _R['warming_up']
        if self._centres is not None:
            f = self._centres[cur['dom']]
            out_r = full & ~((c.spindle_hz_min - c.frequency_margin_hz <= f)
                             & (f <= c.spindle_hz_max + c.frequency_margin_hz))
            reason[out_r & ~decided] = _R['spindle_out_of_range']
            decided |= out_r
        if dev is not None:
            imp = full & (np.nan_to_num(dev, nan=-np.inf) > self.plausibility_n)
            reason[imp & ~decided] = _R['implausible']
            decided |= imp
        with np.errstate(invalid='ignore'):
            noc = full & (est < c.contact_threshold_n)
        reason[noc & ~decided] = _R['no_contact']
        decided |= noc
        lat = full & (cur['lat'] > c.lateral_max_n + c.lateral_margin_n)
        reason[lat & ~decided] = _R['lateral_motion']
        reason[cur['sat']] = _R['saturated']
        reason[cur['mismatch']] = _R['rate_mismatch']
        return reason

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
                res[b:b + BATCH, 1] = np.argmax(part.mean(axis=1), axis=-1)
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
