"""The fused estimator: accurate low-pass force with a bias learned from the drift-free MS model.

**The re-calibrating observer** (``FusionConfig.air_zero``, the default for an MS model trained
with in-air windows; issue 20, docs/drift.md). The output is ``y_lp - b`` with:

* *Air zero*: an air phase starts when the MS estimate is at most ``air_ms_max_n`` (the
  spindle free-running) and, once a zero exists, ``y_lp`` has just dropped (a retract) or the
  force estimate is near zero (an MS dip in a light contact, or the MS window still showing
  air just after a touch-down, is no retract; or the MS low for :data:`AIR_BLOCK_S`). It
  starts with the samples the MS window just vouched for (:data:`AIR_LOOKBACK_S`) and lasts
  until the MS estimate exceeds ``air_ms_max_n + air_ms_hysteresis_n`` for
  :data:`AIR_MS_CONFIRM_SAMPLES` samples and two estimates (some trials' MS reads the
  free-running spindle at 0.2-0.25 N, single estimates jump by 0.3-0.5 N). In it the
  contact force is zero and ``y_lp`` is the sensor's error itself: ``b`` becomes the mean of
  the air samples (all but the last ``air_guard_s``: a touch-down starts before it is seen),
  carried to now with the drift rate.
* *Steps in the air*: ``y_lp`` leaving the air mean by more than ``air_jump_n`` ends the phase
  (a touch-down the 512 ms MS window does not show yet, or a weight taken off). The samples
  after it form a pending phase at once; it becomes the zero if the MS estimate has not risen
  by what the law's lowest scale gives for the step within :data:`AIR_BLOCK_S` (a weight came
  off: the first contact after it is zeroed), and is dropped if it has (a touch-down).
* *Drift rate*: the change between two air zeros over their time apart; without an earlier
  zero, the least-squares slope within one air phase less its noise floor at the phase's
  length (:func:`air_slope_floor`: a 1 s slope is uncertain by about 0.01 N/s, which a long
  contact integrates; a 2 s one by 0.006 N/s), not after a step (its settling is no drift).
* *Law re-fit*: the first ``refit_s`` of steady contact after a zero label the MS law's
  current scale (stone, material, wear): ``scale = sum(y_ms - ms_air) / sum(y_lp - b)``,
  within ``[scale_min, scale_max]``; the bias does not learn meanwhile.
* *Tracking*: afterwards the disagreement ``e = y_lp - b - (y_ms - ms_air) / scale``, averaged
  over ``track_smooth_s``, moves ``b`` and the rate through a critically damped second-order
  filter of time constant ``track_tau_s`` (a ramp without lag) only by its part beyond
  ``track_deadband_n`` (what the MS law's own wander in contact cannot tell apart: on a clean
  sensor the output stays the low-pass minus the last air zero), only while steady and
  plausible (``max_deviation_n``). Right after a zero the deadband is wider
  (``track_fresh_deadband_n``, relaxing to ``track_deadband_n`` with ``track_fresh_s`` of
  time since the zero): a fresh zero leaves the sensor accurate, and drift grows with time,
  so early in a contact a disagreement is more likely the MS law's wander. The relaxation
  runs at the pace of what the drift rate cannot predict: ``track_fresh_s`` holds for a rate
  uncertain by :data:`AIR_SLOPE_SIGMA_1S_N_PER_S` (one 1 s air phase's slope), and a rate
  known better (:attr:`BiasObserver.rate_sigma`: a longer phase, or two zeros, whose rate a
  straight-line drift leaves nothing to add to) slows it by the ratio, at most to
  :data:`TRACK_PACE_MIN` (half: after two zeros 20 s apart the ratio is a sixth), faster
  again if the rate changed between zeros (a drift that is no straight line).

Below, the contact-only Kalman filter used without ``air_zero`` (the models shipped before).

The wrist sensor's low-passed force ``y_lp`` [N] is accurate but carries the sensor's drift,
hysteresis and offset error ``b`` (slow); the MS model's estimate ``y_ms`` [N] is drift-free but
noisier, lags (512 ms window, spindle inertia) and is off by a per-trial error of its own
(friction, supply, motor heating: about 0.1-0.3 N). A scalar Kalman filter with a random-walk
bias state learns the raw bias ``b_raw`` from ``z = y_lp - y_ms`` while the contact is
steady:

    predict:  P += q
    update:   K = P / (P + r);  b_raw += K (z - b_raw);  P *= 1 - K   (only when the gate is open)

``r`` is the MS model's error variance and ``q`` is chosen so that the steady-state gain
corresponds to ``bias_tau_s``; ``P`` starts at ``initial_sigma_n ** 2``.

**Gate.** Learning needs the MS estimate to say contact (``y_ms >= contact_threshold_n``, or
above the in-air level recorded by :meth:`BiasObserver.tare` plus ``air_margin_n``), the MS
estimate within the trained force range, a steady force (the 5 Hz low-pass and a slower
0.5 Hz low-pass of the wrist force differ by less than ``steady_band_n``) and a plausible
disagreement (``|z - b_raw| <= max_deviation_n``: a sensor error, not a pulling force or a
signal the frequency cannot explain; the node's ``plausibility_n``). These conditions
must hold for ``settle_samples`` consecutive samples before the first learning (after start,
:meth:`BiasObserver.reset` or a tare), and those ``settle_samples`` values of ``z`` are then
applied as one averaged (batch) update: a single MS excursion at a touch-down or in the first
steady samples can no longer set the bias on its own (with the prior of 3 N against
``ms_sigma_n`` 0.3 N the first sample alone would get a gain of about 1). Once learned, the
gain is small and later openings learn from their first sample.

**In-air learning** (``air_learning_max_n``, for MS models trained with in-air windows, which
read about 0 N in the air): an MS estimate at most ``air_learning_max_n`` also opens the gate
(steadiness still required; the force range does not apply): ``y_lp - y_ms`` is the sensor's
offset in the air as well, and an offset present before the first contact is learned before
it (a network trained on contact windows only reads about 1 N in the air and must not).

**Offset detection.** The output is ``y_lp - bias`` with the *applied* bias
``bias = b_ref + w * (b_raw - b_ref)``, ``b_ref`` the trusted zero (0, or the reading at the
last :meth:`BiasObserver.tare`) and ``w`` the weight of an offset *decision* with hysteresis
(``d = offset_deadband_n``): the decision switches on when the learned deviation
``|b_raw - b_ref|`` reaches ``2 d`` and off again only when it falls below ``d``. A deviation
below ``d`` is taken for the MS model's own per-trial error and not applied (the output stays
the tare-accurate low-pass), one above ``2 d`` is an offset and applied in full; in between
the previous decision holds. The decision changes only while learning (the gate closes during
force transients), the first one (at the first, settled update) takes effect at once, and a
later change of the decision is faded in or out over ``offset_fade_s`` (no jump of the
estimate). Why a decision and not a graded ramp: the MS model's per-trial error depends on
the force level (e.g. +0.45 N at 1.5 N and +0.95 N at 4 N in one trial), so in a trial with
force steps the raw bias wanders between the levels' errors after every step; a ramp
``clip(|dev| / d - 1, 0, 1) dev`` between ``d`` and ``2 d`` passed that wander on amplified
(slope up to 3), and the estimate kept moving for seconds after each step (a slower step
response than the low-pass's). With the decision the applied bias is either the trusted zero
or the raw bias, never a steep function of it. ``d = 0`` applies the raw bias always.
:func:`offset_deadband_from_validation` derives ``d`` from the MS model's validation RMSE.

:meth:`BiasObserver.tare` (the node's ``~/tare`` service; call it with the tool in the air and
the spindle running) sets the bias so that the current low-passed reading is zero force, as an
F/T driver's tare does, and records the MS model's in-air output: a network trained on contact
windows only need not read zero in the air, and its in-air level is what "no contact" means.

The fusion state is pure Python floats so that the online stream and the batch path run the
same arithmetic (tested equal).
"""

import collections
import math

from grinding_force_estimator.estimator.air_noise import (AIR_SLOPE_NOISE_N_PER_S,
                                                          AIR_SLOPE_SIGMA_1S_N_PER_S,
                                                          air_slope_floor, two_zero_rate_sigma)
from grinding_force_estimator.estimator.fusion_config import FusionConfig

#: The drift rate is taken from two zeros at least this far apart [s].
AIR_RATE_MIN_S = 2.0
#: After a jump in the air, a new air phase may start this much later if the MS still says
#: air [s]: a touch-down shows in the MS estimate within about 0.5 s (window, spindle lag).
AIR_BLOCK_S = 1.0
#: Without an earlier zero, the rate is the slope within one air phase of at least this [s]
#: (5 Hz low-passed noise of about 0.01 N: a slope error of a few mN/s over 0.5 s).
AIR_SLOPE_MIN_S = 0.5
#: The fresh deadband's relaxation never runs slower than this fraction of its pace for a 1 s
#: slope's rate (``FusionConfig.track_fresh_s``): a drift that starts under a heavier load
#: than the contacts before it (the bridge heating in a long pass after light ones) is in no
#: two zeros. Chosen on the development seeds and that case (docs/drift.md): 0.25 kept all of
#: the seeds' gain and followed such heating 0.17 N rms, 0.5 keeps most of it and 0.13 N,
#: the pace of a 1 s slope throughout 0.11 N.
TRACK_PACE_MIN = 0.5
#: A pending air phase after a step is a touch-down once the MS estimate rises above the air
#: level by at least this [N] (the MS estimate wanders by about 0.05 N rms in the air)...
AIR_MS_NOISE_N = 0.1
#: An air phase starts with the samples of up to this long before the MS estimate said air
#: [s] (:meth:`BiasObserver._air_lookback`): the 512 ms window, less the part a touch-down
#: or a retract at its end can hide in.
AIR_LOOKBACK_S = 0.4
#: The MS estimate ends an air phase (or confirms a touch-down) only after this many samples
#: in a row above its level, and two MS estimates (``FusionConfig.ms_every + 1`` samples
#: when longer): single MS estimates jump by 0.3-0.5 N in the air, and one held estimate
#: lasts ``ms_every`` samples.
AIR_MS_CONFIRM_SAMPLES = 20
#: The touch-down check starts after this many air samples (their mean is the reference).
AIR_JUMP_MIN_SAMPLES = 20


class BiasObserver:
    """The scalar Kalman filter of the module docstring; one :meth:`update` per sample."""

    #: Reasons the gate is closed (reported by :attr:`state`).
    STATES = ('learning', 'warming_up', 'no_contact', 'out_of_range', 'unsteady', 'settling',
              'implausible', 'air', 'air_zero', 'touch_down', 'no_zero', 'refit')

    def __init__(self, config=FusionConfig(), initial_bias_n=0.0, max_deviation_n=math.inf):
        #: the gate also needs ``|y_lp - y_ms - raw_bias| <= max_deviation_n`` [N]: a larger
        #: disagreement is no sensor error the observer may learn (the pipeline's
        #: plausibility bound, :attr:`PipelineConfig.plausibility_n`)
        self.max_deviation_n = float(max_deviation_n)
        self.config = config
        # steady-state gain of a random-walk KF: K ~ sqrt(q / r) for small K
        k_inf = 1.0 / (config.bias_tau_s * config.sample_rate_hz)
        self._r = config.ms_sigma_n ** 2
        self._q = self._r * k_inf ** 2 / (1.0 - k_inf)
        fs = config.sample_rate_hz
        w = 1.0 / (config.track_tau_s * fs)     # tracker: s^2 + 2 w s + w^2 per sample
        self._alpha, self._beta = 2.0 * w, w * w * fs
        self._air_guard = int(round(config.air_guard_s * fs))
        self._air_min = max(1, int(round(config.air_min_s * fs)))
        self._air_slope_min = int(round(AIR_SLOPE_MIN_S * fs))
        self._air_block = int(round(AIR_BLOCK_S * fs))
        self._recent = collections.deque(maxlen=max(1, int(round(AIR_LOOKBACK_S * fs))))
        self._lp_max = collections.deque()
        self._air_exit_n = config.air_ms_max_n + config.air_ms_hysteresis_n
        self._ms_confirm = max(AIR_MS_CONFIRM_SAMPLES, config.ms_every + 1)
        self._ms_low = 0
        self._ms_high = 0
        self._refit_n = max(1, int(round(config.refit_s * fs)))
        self._fresh_rate = 1.0 / (config.track_fresh_s * fs)   # [1 / sample]
        self._smooth_a = 1.0 if config.track_smooth_s <= 0 else \
            1.0 - math.exp(-1.0 / (config.track_smooth_s * fs))
        self.reset(initial_bias_n)

    def reset(self, bias_n=0.0, sigma_n=None):
        """Trust ``bias_n`` [N] as the zero (raw and applied bias, the deadband's reference),
        with standard deviation ``sigma_n`` [N] (default: the prior)."""
        self.raw_bias = float(bias_n)
        #: the trusted zero the deadband is measured from [N] (initial bias or last tare)
        self.reference_bias = float(bias_n)
        s = self.config.initial_sigma_n if sigma_n is None else float(sigma_n)
        self.p = s * s
        self.state = 'warming_up'
        self._run = 0           # consecutive gate-open samples
        self._z_sum = 0.0       # sum of z over the current opening's settling samples
        self.learned = False    # True after the first (settled, averaged) update
        #: the offset decision (module docstring): True = the raw bias is an offset
        self.offset_detected = False
        self._w = 0.0           # weight of the raw bias in the applied one (fades to the decision)
        if not hasattr(self, 'air_level_n'):
            #: MS estimate in the air recorded by :meth:`tare` [N] (None: not tared)
            self.air_level_n = None
        #: re-calibrating observer (``air_zero``): drift rate [N/s], law scale (MS estimate
        #: above its air level per newton), the MS air level [N], zeros taken, the sample
        #: count at the last zero, and whether the law is re-fitted at the next contact
        self.rate = 0.0
        self.scale = 1.0
        self.ms_air_n = 0.0
        self.zeros = 0
        self.last_zero_sample = None
        self.refit_pending = False
        self._k = 0
        self._last_zero = None
        self._fit = [0.0, 0.0, 0]
        self._e_s = 0.0         # the tracker's smoothed disagreement [N]
        #: the drift rate's uncertainty [N/s] (:func:`air_slope_floor` for one phase's slope,
        #: :func:`two_zero_rate_sigma` for two zeros); no rate measured yet: the floor's cap
        self.rate_sigma = AIR_SLOPE_NOISE_N_PER_S
        self._rate2 = None      # the last rate from two zeros [N/s] (None: none yet)
        self._air_reset()

    def restart(self):
        """Warm up again (e.g. after an input gap) keeping everything learned."""
        self._run = 0
        self._z_sum = 0.0
        self.state = 'warming_up'
        if self.config.air_zero:
            self._air_reset()
            self._recent.clear()

    def tare(self, y_lp, y_ms=None):
        """Zero force now (tool in the air): bias = the low-passed reading ``y_lp`` [N].

        ``y_ms``: the MS estimate at this moment [N], recorded as the in-air level (None keeps
        the previous one). The bias is then trusted as a measurement of the MS model's
        accuracy (standard deviation ``ms_sigma_n``).
        """
        if self.config.air_zero:
            self.raw_bias = self.reference_bias = float(y_lp)
            self.rate = 0.0             # a tare measures no rate
            self.rate_sigma = AIR_SLOPE_NOISE_N_PER_S
            self._rate2 = None
            self._air_reset()
            self._last_zero = (float(y_lp), self._k)
            self.zeros += 1
            self.last_zero_sample = self._k
            self.refit_pending = True
            self._fit = [0.0, 0.0, 0]
            self._e_s = 0.0
            if y_ms is not None:
                self.ms_air_n = self.air_level_n = float(y_ms)
            return
        self.reset(float(y_lp), self.config.ms_sigma_n)
        if y_ms is not None:
            self.air_level_n = float(y_ms)

    @property
    def samples(self):
        """Samples seen since the last reset (the clock of :attr:`zero_measured_at`)."""
        return self._k

    @property
    def zero_measured_at(self):
        """The sample (on :attr:`samples`' clock) the trusted zero was measured at: the middle
        of its air phase, or the tare; None before the first."""
        return None if self._last_zero is None else self._last_zero[1]

    @property
    def bias(self):
        """The applied bias [N]: the raw bias weighted by the offset decision (module
        docstring)."""
        if self.config.offset_deadband_n <= 0.0:   # always so with air_zero
            return self.raw_bias
        if self._w <= 0.0:
            return self.reference_bias
        if self._w >= 1.0:
            return self.raw_bias
        return self.reference_bias + self._w * (self.raw_bias - self.reference_bias)

    def _decide(self, first):
        """The offset decision with hysteresis after a learning step; ``first``: the first
        update (the decision takes effect at once)."""
        d = self.config.offset_deadband_n
        dev = abs(self.raw_bias - self.reference_bias)
        if not self.offset_detected and dev >= 2.0 * d:
            self.offset_detected = True
        elif self.offset_detected and dev < d:
            self.offset_detected = False
        if first:
            self._w = 1.0 if self.offset_detected else 0.0

    def _fade(self):
        """One sample of fading the applied weight towards the decision."""
        target = 1.0 if self.offset_detected else 0.0
        if self._w == target:
            return
        c = self.config
        step = 1.0 if c.offset_fade_s <= 0.0 else 1.0 / (c.offset_fade_s * c.sample_rate_hz)
        self._w = min(target, self._w + step) if target > self._w else max(target,
                                                                            self._w - step)

    @property
    def contact_threshold_n(self):
        """The MS estimate [N] above which the tool is taken to be in contact."""
        c = self.config
        if self.air_level_n is None:
            return c.contact_threshold_n
        return max(c.contact_threshold_n, self.air_level_n + c.air_margin_n)

    @property
    def sigma_n(self):
        """Standard deviation of the raw bias estimate [N]."""
        return math.sqrt(self.p)

    def update(self, y_lp, y_slow, y_ms):
        """One sample: low-passed force, slow low-pass, MS estimate (None in warm-up) [N]."""
        c = self.config
        if c.air_zero:
            return self._update_air(y_lp, y_slow, y_ms)
        self.p += self._q
        if y_ms is None:
            self.state = 'warming_up'
        elif y_ms < self.contact_threshold_n and not y_ms <= c.air_learning_max_n:
            self.state = 'no_contact'
        elif not (c.force_min_n <= y_ms <= c.force_max_n or y_ms <= c.air_learning_max_n):
            self.state = 'out_of_range'
        elif abs(y_lp - y_slow) > c.steady_band_n:
            self.state = 'unsteady'
        elif abs(y_lp - y_ms - self.raw_bias) > self.max_deviation_n:
            self.state = 'implausible'
        else:
            z = y_lp - y_ms
            self._run += 1
            n = c.settle_samples
            if not self.learned and self._run < n:
                self._z_sum += z
                self.state = 'settling'
            else:
                first = not self.learned
                if first:               # the settling samples as one batch of n measurements
                    n_eff, z = n, (self._z_sum + z) / n
                    self._z_sum = 0.0
                    self.learned = True
                else:
                    n_eff = 1
                self.state = 'learning'
                k = self.p * n_eff / (self.p * n_eff + self._r)
                self.raw_bias += k * (z - self.raw_bias)
                self.p *= 1.0 - k
                self._decide(first)
            self._fade()
            return y_lp - self.bias
        self._run = 0
        self._z_sum = 0.0
        self._fade()
        return y_lp - self.bias


    # ----- the re-calibrating observer (``air_zero``) -----------------------------------------
    def _air_reset(self):
        """Forget the current air phase (its samples, a pending step); the tool is then taken
        to be out of the air until the MS estimate says air again."""
        self._air_fifo = collections.deque()
        self._air_all = [0.0, 0, 0.0]       # sums of lp, count and ms of every sample
        self._air_sum = [0.0, 0.0, 0.0, 0, 0.0, 0.0]  # committed: sums lp, ms, k, count,
        # k^2, lp k (the zero and its slope by least squares; the slope's from live samples)
        self._air_ss = [0.0, 0.0, 0, 0.0, 0.0]         # live: sums lp, k, count, k^2, lp k
        self._in_air = False
        self._pending_k = None      # a step in the air: confirmed as air at this sample
        self._pending_ms = 0.0      # ... unless the MS estimate rises first from this [N]
        self._step_from = 0.0       # ... by its share of the step from this level [N]
        self._skip_k = 0            # samples before this one are not used (step settling)
        self._stepped = False       # the phase began at a step in the air

    def _air_start(self):
        """Begin a fresh air phase (at a step: a pending one, see :meth:`_on_jump`)."""
        self._air_fifo = collections.deque()
        self._air_all = [0.0, 0, 0.0]
        self._air_sum = [0.0, 0.0, 0.0, 0, 0.0, 0.0]
        self._air_ss = [0.0, 0.0, 0, 0.0, 0.0]
        self._in_air = True
        self._stepped = False

    def _air_add(self, y_lp, y_ms, k, live=True):
        """One air sample into the phase (committed once ``air_guard_s`` old); ``live``
        False: a looked-back sample (:meth:`_air_lookback`), for the zero, not the slope."""
        s_all, n_all, m_all = self._air_all
        self._air_all = [s_all + y_lp, n_all + 1, m_all + y_ms]
        if n_all + 1 == AIR_JUMP_MIN_SAMPLES:   # the touch-down reference: the first samples
            self._air_ref = ((s_all + y_lp) / (n_all + 1), k - n_all / 2)
        self._air_fifo.append((y_lp, y_ms, k, live))
        if len(self._air_fifo) > self._air_guard:
            lp, ms, kk, lv = self._air_fifo.popleft()
            a = self._air_sum
            self._air_sum = [a[0] + lp, a[1] + ms, a[2] + kk, a[3] + 1, a[4] + kk * kk,
                             a[5] + lp * kk]
            if lv:
                b = self._air_ss
                self._air_ss = [b[0] + lp, b[1] + kk, b[2] + 1, b[3] + kk * kk, b[4] + lp * kk]

    def _air_lookback(self, y_lp, y_ms):
        """Start the air phase with the samples of the last :data:`AIR_LOOKBACK_S` that the
        MS estimate now says were air too (its 512 ms window ends now and shows the spindle
        free-running; the window covers them, so earlier MS readings do not matter), back to
        the first that left ``y_lp`` by half of ``air_jump_n`` (a retract, a step); samples of
        the MS warm-up count with the current MS estimate. At start-up this is the only air a
        short tare phase has; after an MS excursion ended a phase too short for a zero, its
        samples come back."""
        keep = []
        for lp, ms, k in reversed(self._recent):
            if abs(lp - y_lp) > 0.5 * self.config.air_jump_n:
                break
            keep.append((lp, y_ms if ms is None else ms, k))
        for lp, ms, k in reversed(keep):
            self._air_add(lp, ms, k, live=False)

    def _on_jump(self, ref_n):
        """The low-pass left the air phase's level ``ref_n`` [N]: a touch-down the 512 ms MS window
        does not show yet, or a load step in the air (a weight taken off). The phase so far
        gives its zero (unless itself pending); the samples after the step form a pending
        phase, confirmed as air after :data:`AIR_BLOCK_S` unless the MS estimate rises first
        by half of what the law's lowest scale gives for the step so far, and at least
        :data:`AIR_MS_NOISE_N` (a contact). A
        pending phase restarts (same deadline) when the reading leaves the mean of its first
        samples by half of ``air_jump_n``: the tail of a step that is not over yet."""
        s_all, n_all, m_all = self._air_all
        if self._pending_k is None:     # a step while pending (a slow one) keeps its deadline,
            self._end_air()             # its MS air level and the level before the step
            self._pending_k = self._k + self._air_block
            self._pending_ms = m_all / n_all
            self._step_from = ref_n
        pending = self._pending_k, self._pending_ms, self._step_from
        self._air_start()
        self._pending_k, self._pending_ms, self._step_from = pending
        self._stepped = True            # settling after a step: its slope is no drift rate
        self._skip_k = self._k + self._air_guard

    def _air_zero_now(self):
        """The zero of the committed air samples, if there are enough: (zero [N], MS air
        level [N], mean sample index) or None."""
        s_lp, s_ms, s_k, n, s_kk, s_lk = self._air_sum
        if n < self._air_min:
            return None
        return s_lp / n, s_ms / n, s_k / n

    def _air_slope(self):
        """The least-squares drift rate of the committed air samples and their time span:
        ``(rate [N/s], span [s])``, or None (too few)."""
        s_lp, s_k, n, s_kk, s_lk = self._air_ss
        if n < self._air_slope_min:
            return None
        var = s_kk - s_k * s_k / n
        fs = self.config.sample_rate_hz
        return (s_lk - s_lp * s_k / n) / var * fs, n / fs

    def _end_air(self):
        """Close an air phase: its zero becomes the trusted one, the drift rate is the change
        since the last zero, and the law is re-fitted at the next contact (a pending phase,
        never confirmed, is dropped)."""
        z = None if self._pending_k is not None else self._air_zero_now()
        slope = None if self._stepped else self._air_slope()
        self._air_reset()
        if z is None:
            return
        zero, ms_air, k_mean = z
        c = self.config
        dt = None if self._last_zero is None else \
            (k_mean - self._last_zero[1]) / c.sample_rate_hz
        if dt is not None and dt >= AIR_RATE_MIN_S:     # the drift since the last zero
            r = max(-c.max_rate_n_per_s, min(c.max_rate_n_per_s,
                                             (zero - self._last_zero[0]) / dt))
            self.rate_sigma = two_zero_rate_sigma(
                dt, None if self._rate2 is None else r - self._rate2)
            self.rate = self._rate2 = r
        elif slope is not None:         # no earlier zero: the slope within this air phase,
            slope, length_s = slope         # less its noise floor at the phase's length
            n = air_slope_floor(length_s)
            slope = slope - n if slope > n else (slope + n if slope < -n else 0.0)
            self.rate = max(-c.max_rate_n_per_s, min(c.max_rate_n_per_s, slope))
            self.rate_sigma = n
        self._last_zero = (zero, k_mean)
        self.raw_bias = zero + self.rate * (self._k - k_mean) / c.sample_rate_hz
        self.reference_bias = zero
        self.ms_air_n = ms_air
        self.zeros += 1
        self.last_zero_sample = self._k
        self.p = (c.ms_sigma_n * 0.1) ** 2
        self._fit = [0.0, 0.0, 0]
        self._e_s = 0.0
        self.refit_pending = True

    def _air_enters(self, y_lp, y_ms):
        """Whether an air phase starts at this sample: the MS estimate at most
        ``air_ms_max_n`` and, once a zero exists, a retract: ``y_lp`` half of ``refit_min_n``
        below its largest value of the last :data:`AIR_BLOCK_S`, or the force estimate at most
        ``air_jump_n`` plus what an unseen drift rate (:data:`AIR_SLOPE_NOISE_N_PER_S`) can
        have added since the last zero, up to ``refit_min_n`` (an MS dip in a light contact,
        or the MS window still showing air just after a touch-down, is no retract); or the MS
        estimate low for :data:`AIR_BLOCK_S` on end (the spectrum alone)."""
        c = self.config
        if y_ms > c.air_ms_max_n:
            self._ms_low = 0
            return False
        self._ms_low += 1
        if self._last_zero is None or self._ms_low >= self._air_block:
            return True
        if self._lp_max[0][1] - y_lp >= 0.5 * c.refit_min_n:
            return True                 # a retract within the last AIR_BLOCK_S
        dt = (self._k - self.last_zero_sample) / c.sample_rate_hz
        tolerance = min(c.air_jump_n + AIR_SLOPE_NOISE_N_PER_S * dt,
                        max(c.air_jump_n, c.refit_min_n))
        return y_lp - self.raw_bias <= tolerance

    def _update_air(self, y_lp, y_slow, y_ms):
        c = self.config
        self._k += 1
        self.raw_bias += self.rate / c.sample_rate_hz
        self.p += self._q
        m = self._lp_max                # the largest y_lp of the last AIR_BLOCK_S
        while m and m[-1][1] <= y_lp:
            m.pop()
        m.append((self._k, y_lp))
        if m[0][0] <= self._k - self._air_block:
            m.popleft()
        if y_ms is not None and not self._in_air and self._air_enters(y_lp, y_ms):
            self._air_start()
            self._air_lookback(y_lp, y_ms)
        self._recent.append((y_lp, y_ms, self._k))
        if self._in_air and y_ms is not None and y_ms > (
                self._air_exit_n if self._pending_k is None else self._pending_ms + max(
                    AIR_MS_NOISE_N, 0.5 * c.scale_min * abs(y_lp - self._step_from))):
            self._ms_high += 1
            if self._ms_high >= self._ms_confirm:
                self._end_air()                 # contact (a pending step: a touch-down)
        else:
            self._ms_high = 0
        if self._in_air:
            if self._pending_k is not None and self._k >= self._pending_k:
                self._pending_k = None          # the MS still says air: a weight came off
            if self._k < self._skip_k:
                self.state = 'touch_down'
                return y_lp - self.raw_bias
            s_all, n_all, m_all = self._air_all
            if n_all >= AIR_JUMP_MIN_SAMPLES:   # carried with the drift rate
                ref = self._air_ref[0] + self.rate * (self._k - self._air_ref[1]) / \
                    c.sample_rate_hz
                jump = c.air_jump_n if self._pending_k is None else 0.5 * c.air_jump_n
            if n_all >= AIR_JUMP_MIN_SAMPLES and abs(y_lp - ref) > jump:
                self._on_jump(ref)
                self.state = 'touch_down'
                return y_lp - self.raw_bias
            self._air_add(y_lp, y_ms, self._k)
            z = None if self._pending_k is not None else self._air_zero_now()
            if z is None:
                self.state = 'air' if self._pending_k is None else 'touch_down'
            else:                               # the running zero, carried to now
                self.raw_bias = z[0] + self.rate * (self._k - z[2]) / c.sample_rate_hz
                self.state = 'air_zero'
            return y_lp - self.raw_bias
        if y_ms is None:
            self.state = 'warming_up'
            return y_lp - self.raw_bias
        if self._last_zero is None:
            self.state = 'no_zero'
            return y_lp - self.raw_bias
        if abs(y_lp - y_slow) > c.steady_band_n:
            self.state = 'unsteady'
            return y_lp - self.raw_bias
        if not c.force_min_n <= y_ms <= c.force_max_n:
            self.state = 'out_of_range'
            return y_lp - self.raw_bias
        force = y_lp - self.raw_bias
        if self.refit_pending:
            if force < c.refit_min_n:
                self.state = 'no_contact'
                return force
            f = self._fit
            self._fit = [f[0] + (y_ms - self.ms_air_n), f[1] + force, f[2] + 1]
            self.state = 'refit'
            if self._fit[2] >= self._refit_n:
                s = self._fit[0] / self._fit[1]
                self.scale = max(c.scale_min, min(c.scale_max, s))
                self.refit_pending = False
            return force
        f_ms = (y_ms - self.ms_air_n) / self.scale
        e = force - f_ms
        if abs(e) > self.max_deviation_n:
            self.state = 'implausible'
            return force
        self._e_s += self._smooth_a * (e - self._e_s)
        d = c.track_deadband_n
        if c.track_fresh_deadband_n > d:
            t = (self._k - self.last_zero_sample) * self._fresh_rate * max(
                TRACK_PACE_MIN, self.rate_sigma / AIR_SLOPE_SIGMA_1S_N_PER_S)
            d += (c.track_fresh_deadband_n - d) * math.exp(-t)
        e = self._e_s - d if self._e_s > d else (self._e_s + d if self._e_s < -d else 0.0)
        self.raw_bias += self._alpha * e
        r = self.rate + self._beta * e
        self.rate = max(-c.max_rate_n_per_s, min(c.max_rate_n_per_s, r))
        self.state = 'learning'
        return y_lp - self.raw_bias
