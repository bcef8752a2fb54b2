"""The input rules of the estimator's policy, each once (shared by node and replay).

* :class:`InputGuard` - the bad-input policy (non-finite, out of order, gaps, jumps back,
  frame changes); :class:`SilenceCheck` - a stop on the arrival clock.
* :class:`RateCheck` - the input rate from the stamps against the model's.
* :class:`SaturationCheck` - a saturated sensor, kept out of every state.

Each has a per-sample method (:class:`~estimator.pipeline.EstimatorPipeline`, the node) and a
vectorised one (:class:`~estimator.batch_pipeline.BatchPipeline`, replay), tested equal
(test/test_policy_rules.py).
"""

import math

import numpy as np

from grinding_force_estimator.errors import ConfigError

NS_PER_S = 1_000_000_000


class InputGuard:
    """The bad-input policy (shared by node and replay): :meth:`check` per sample,
    :meth:`check_many` for a chunk (the same decisions and counters, tested).

    :meth:`check` returns one of:

    * ``ACCEPT`` - use the sample.
    * ``RESET`` - use the sample, but first forget the buffer and warm up again. Happens when
      the stamp advanced by more than ``max_gap_ns`` since the last accepted sample (a gap:
      the window would mix two unrelated stretches of signal), when it jumped BACK by more
      than ``max_gap_ns`` (a bag replayed in a loop, a simulator restarted), and when the
      ``frame_id`` changed (a different sensor).
    * ``NONFINITE`` - drop: a NaN/Inf value in the wrench. Never stored, never published.
    * ``OUT_OF_ORDER`` - drop: the stamp repeats or went back by at most ``max_gap_ns``
      (a duplicated or re-ordered message).

    Counters (since construction): ``accepted``, ``resets``, ``gaps``, ``jumps_back``,
    ``frame_changes``, ``nonfinite``, ``out_of_order`` and ``missing`` (samples missing in the
    stamp sequence at ``sample_period_ns``, counted on gaps of more than 1.5 periods that are
    not long enough to reset).
    """

    ACCEPT, RESET, NONFINITE, OUT_OF_ORDER = 0, 1, 2, 3
    COUNTERS = ('accepted', 'resets', 'gaps', 'jumps_back', 'frame_changes', 'nonfinite',
                'out_of_order', 'missing')

    def __init__(self, max_gap_ns=50_000_000, sample_period_ns=1_000_000):
        if int(max_gap_ns) <= 0 or int(sample_period_ns) <= 0:
            raise ConfigError(f'InputGuard max_gap_ns={max_gap_ns!r} and sample_period_ns='
                              f'{sample_period_ns!r} must be > 0')
        self.max_gap_ns = int(max_gap_ns)
        self.sample_period_ns = int(sample_period_ns)
        #: a stamp interval above this (1.5 periods) counts missing samples [ns]
        self.late_ns = self.sample_period_ns * 3 // 2
        self.last_stamp_ns = None
        self.frame_id = None
        self.accepted = self.resets = self.gaps = self.jumps_back = self.frame_changes = 0
        self.nonfinite = self.out_of_order = self.missing = 0

    def counters(self):
        """The counters as a dict (:data:`COUNTERS`)."""
        return {k: getattr(self, k) for k in self.COUNTERS}

    def _missing(self, dt):
        """Samples missing in a stamp interval ``dt`` [ns] above :attr:`late_ns`."""
        return (dt + self.sample_period_ns // 2) // self.sample_period_ns - 1

    def check(self, stamp_ns, frame_id, finite):
        """Classify one sample: ``stamp_ns`` int [ns], ``frame_id`` str, ``finite`` bool."""
        if not finite:
            self.nonfinite += 1
            return self.NONFINITE
        last = self.last_stamp_ns
        action = self.ACCEPT
        if last is None:
            self.frame_id = frame_id
        else:
            dt = stamp_ns - last
            if dt <= 0:
                if -dt <= self.max_gap_ns:
                    self.out_of_order += 1
                    return self.OUT_OF_ORDER
                self.jumps_back += 1
                action = self.RESET
            elif dt > self.max_gap_ns:
                self.gaps += 1
                action = self.RESET
            elif dt > self.late_ns:
                self.missing += self._missing(dt)
            if frame_id != self.frame_id:
                self.frame_changes += 1
                self.frame_id = frame_id
                action = self.RESET
        if action == self.RESET:
            self.resets += 1
        self.last_stamp_ns = stamp_ns
        self.accepted += 1
        return action

    def check_many(self, stamps_ns, frames, finite):
        """:meth:`check` over a chunk: ``stamps_ns`` int64 ``[shape=(n,)]`` [ns], ``frames``
        one str or ``n`` of them, ``finite`` bool ``[shape=(n,)]``. Returns ``(accepted,
        reset)``: the indices of the accepted samples ``[shape=(m,)]`` and whether each resets
        first ``[shape=(m,)]``. Stamps that only increase are decided with numpy; a chunk with
        a repeated or older stamp runs :meth:`check` sample by sample."""
        n = stamps_ns.shape[0]
        one = isinstance(frames, str)
        fi = np.flatnonzero(finite)
        sf = stamps_ns[fi]
        last = self.last_stamp_ns
        dt = np.diff(sf, prepend=sf[:1] if last is None else np.int64(last))
        if fi.size and not (np.all(dt[1:] > 0) and (last is None or dt[0] > 0)):
            acc, reset = [], []
            seq = [frames] * n if one else frames
            for i, (s, f, ok) in enumerate(zip(stamps_ns.tolist(), seq, finite.tolist())):
                a = self.check(s, f, ok)
                if a <= self.RESET:
                    acc.append(i)
                    reset.append(a == self.RESET)
            return np.asarray(acc, np.int64), np.asarray(reset, bool)
        self.nonfinite += int(n - fi.size)
        if not fi.size:
            return fi, np.zeros(0, bool)
        gap = dt > self.max_gap_ns
        if one:
            change = np.zeros(fi.size, bool)
            change[0] = self.frame_id is not None and frames != self.frame_id
            self.frame_id = frames
        else:
            fr = np.asarray([frames[i] for i in fi.tolist()], dtype=object)
            prev = np.empty(fi.size, dtype=object)
            prev[1:] = fr[:-1]
            prev[0] = fr[0] if self.frame_id is None else self.frame_id
            change = fr != prev
            self.frame_id = fr[-1]
        if last is None:
            gap[0] = change[0] = False
        late = (dt > self.late_ns) & ~gap
        self.missing += int(self._missing(dt[late]).sum())
        reset = gap | change
        self.gaps += int(gap.sum())
        self.frame_changes += int(change.sum())
        self.resets += int(reset.sum())
        self.accepted += int(fi.size)
        self.last_stamp_ns = int(sf[-1])
        return fi, reset


class SilenceCheck:
    """A silence: more than ``max_silence_ns`` on the arrival clock since the previous sample
    (accepted or not); the pipeline then resets. :meth:`check` per sample, :meth:`check_many`
    for a chunk; :attr:`silences` counts them."""

    def __init__(self, max_silence_ns):
        self.max_silence_ns = int(max_silence_ns)
        self.last_arrival_ns = None
        self.silences = 0

    def check(self, arrival_ns):
        """One sample's arrival time [ns]; True when a silence ends at it."""
        last = self.last_arrival_ns
        self.last_arrival_ns = arrival_ns
        if last is not None and arrival_ns - last > self.max_silence_ns:
            self.silences += 1
            return True
        return False

    def check_many(self, arrival_ns):
        """:meth:`check` over int64 arrival times ``[shape=(n,)]`` [ns]; bool ``[shape=(n,)]``."""
        n = arrival_ns.shape[0]
        if n == 0:
            return np.zeros(0, bool)
        prev = np.empty(n, np.int64)
        prev[1:] = arrival_ns[:-1]
        prev[0] = arrival_ns[0] if self.last_arrival_ns is None else self.last_arrival_ns
        silent = arrival_ns - prev > self.max_silence_ns
        self.last_arrival_ns = int(arrival_ns[-1])
        self.silences += int(silent.sum())
        return silent


class RateCheck:
    """The input rate from the stamps of the last second of samples, against the model's.

    A mismatch: fewer than half of the last ``round(sample_rate_hz)`` stamp intervals (at
    least ``max(5, n // 20)`` of them) lie within ``tolerance`` of the period (``|interval -
    period| <= tolerance * period`` is on-rate, both edges included). :meth:`update` per
    sample, :meth:`update_many` for a chunk (the same flags and state, tested).
    """

    def __init__(self, sample_rate_hz, tolerance):
        self.period_ns = int(round(NS_PER_S / sample_rate_hz))
        #: an interval within this of the period is on-rate [ns]
        self.tolerance_ns = int(tolerance * self.period_ns)
        #: intervals judged (the last second)
        self.intervals = max(10, int(round(sample_rate_hz)))
        #: intervals needed before a mismatch is reported
        self.min_intervals = max(5, self.intervals // 20)
        self.mismatches = 0         # transitions into a mismatch
        self.reset()

    def reset(self):
        """Forget the intervals (after an input reset): the new stream's rate is unknown, no
        mismatch until its own intervals show one (they do within ``max(5, n // 20)`` samples,
        long before the window of a model is full)."""
        self.mismatch = False
        self._dt = [0] * self.intervals
        self._on = [False] * self.intervals
        self._i = self._count = self._on_count = self._dt_sum = 0
        self._prev_ns = None

    @property
    def rate_hz(self):
        """Input rate [Hz] from the stamps of the last (up to 1 s of) samples; NaN if unknown."""
        return self._count * NS_PER_S / self._dt_sum if self._dt_sum > 0 else math.nan

    def update(self, stamp_ns):
        """One accepted sample's stamp [ns]; returns :attr:`mismatch`."""
        prev = self._prev_ns
        self._prev_ns = stamp_ns
        if prev is None:
            return self.mismatch
        dt = stamp_ns - prev
        on = abs(dt - self.period_ns) <= self.tolerance_ns
        i = self._i
        if self._count == self.intervals:
            self._dt_sum -= self._dt[i]
            self._on_count -= self._on[i]
        else:
            self._count += 1
        self._dt[i], self._on[i] = dt, on
        self._dt_sum += dt
        self._on_count += on
        self._i = i + 1 if i + 1 < self.intervals else 0
        mismatch = self._count >= self.min_intervals and 2 * self._on_count < self._count
        if mismatch and not self.mismatch:
            self.mismatches += 1
        self.mismatch = mismatch
        return mismatch

    def update_many(self, stamps_ns):
        """:meth:`update` over int64 stamps ``[shape=(n,)]`` [ns]; the flags ``[shape=(n,)]``."""
        m = stamps_ns.shape[0]
        flags = np.empty(m, bool)
        if m == 0:
            return flags
        if self._prev_ns is None:
            flags[0] = self.mismatch
            dts, first = np.diff(stamps_ns), 1
        else:
            dts, first = np.diff(stamps_ns, prepend=np.int64(self._prev_ns)), 0
        self._prev_ns = int(stamps_ns[-1])
        c, i = self._count, self._i
        order = list(range(i, c)) + list(range(i)) if c == self.intervals else list(range(c))
        old_dt = np.asarray([self._dt[j] for j in order], np.int64)
        old_on = np.asarray([self._on[j] for j in order], bool)
        on = np.abs(dts - self.period_ns) <= self.tolerance_ns
        all_on = np.concatenate([old_on, on])
        cum = np.concatenate([[0], np.cumsum(all_on)])
        pos = old_on.size + np.arange(1, on.size + 1)       # intervals so far, this one too
        count = np.minimum(pos, self.intervals)
        flags[first:] = (count >= self.min_intervals) & (2 * (cum[pos] - cum[pos - count])
                                                         < count)
        prev = np.concatenate([[self.mismatch], flags[:-1]])
        self.mismatches += int((flags & ~prev).sum())
        self.mismatch = bool(flags[-1])
        keep_dt = np.concatenate([old_dt, dts])[-self.intervals:].tolist()
        keep_on = all_on[-self.intervals:].tolist()
        k = len(keep_dt)
        pad = self.intervals - k
        self._dt, self._on = keep_dt + [0] * pad, keep_on + [False] * pad
        self._i, self._count = k % self.intervals, k
        self._on_count, self._dt_sum = sum(keep_on), sum(keep_dt)
        return flags


class SaturationCheck:
    """A saturated sensor: ``|fx|``, ``|fy|`` or ``|fz|`` above ``limit_n`` [N] (strictly).

    A saturated sample enters no state of the estimator (no low-pass, no window, no bias
    observer, no lateral low-pass, no pass-through low-pass): the values it would have fed
    are not forces. Because the window then joins the samples before and after the
    saturation, the ``hold`` samples after it (``window - 1`` for window and fused models, 0
    for the low-pass) are still reported ``saturated`` (their window still holds a splice);
    the low-pass, and so the fallback published meanwhile, is right from the first sample
    back. A reset (an empty window) ends the hold.

    :meth:`check` per sample and :meth:`check_many` for a chunk return ``CLEAN``,
    ``SATURATED`` or ``HELD`` (clean, but its window still holds the splice).
    :attr:`samples` counts saturated samples, :attr:`events` the transitions into saturation
    (log one line per event), :attr:`active` is True while the last sample was saturated.
    """

    CLEAN, SATURATED, HELD = 0, 1, 2

    def __init__(self, limit_n, hold):
        self.limit_n = float(limit_n)
        self.hold = int(hold)
        self.samples = self.events = 0
        self.active = False
        self._left = 0            # samples of the current hold still to come

    def reset(self):
        """The window was emptied: no splice left to hold."""
        self._left = 0

    @property
    def holding(self):
        """True while clean samples are still ``HELD`` after a saturation."""
        return self._left > 0

    def check(self, fx, fy, fz):
        """One accepted sample's forces [N]: ``CLEAN``, ``SATURATED`` or ``HELD``."""
        s = self.limit_n
        if abs(fz) > s or abs(fx) > s or abs(fy) > s:
            self.samples += 1
            if not self.active:
                self.events += 1
                self.active = True
            self._left = self.hold
            return self.SATURATED
        self.active = False
        if self._left:
            self._left -= 1
            return self.HELD
        return self.CLEAN

    def check_many(self, values):
        """:meth:`check` over ``values`` ``[shape=(n, 6)]``; int codes ``[shape=(n,)]``."""
        n = values.shape[0]
        sat = np.any(np.abs(values[:, :3]) > self.limit_n, axis=1)
        codes = sat.astype(np.int64)
        if n == 0:
            return codes
        prev = np.concatenate([[self.active], sat[:-1]])
        self.events += int((sat & ~prev).sum())
        self.samples += int(sat.sum())
        self.active = bool(sat[-1])
        clean = ~sat
        cum = np.cumsum(clean)                      # clean samples up to and including i
        last = np.maximum.accumulate(np.where(sat, np.arange(n), -1))
        since = np.where(last >= 0, cum - cum[np.maximum(last, 0)], cum)
        limit = np.where(last >= 0, self.hold, self._left)
        codes[clean & (since <= limit)] = self.HELD
        self._left = max(0, int(limit[-1]) - int(since[-1]))
        return codes
