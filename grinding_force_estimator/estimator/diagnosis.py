"""Self-diagnosis: when the estimate should not be trusted, and what to publish instead.

The frequency method rests on three assumptions, each checked on every sample:

* ``spindle_out_of_range``: the dominant vibration frequency of the window (the kept mel band
  with the most energy, averaged over the 17 frames) lies outside the range seen in training
  (plus a margin of ``frequency_margin_hz``). A stalled, over-speeding or different spindle is
  outside the model's experience.
* ``implausible``: the MS estimate and the low-passed wrist force (minus the tare or learned
  bias) differ by more than a sensor error can explain (the pipeline's plausibility bound): a
  pulling force, a load on another axis, a signal whose vibration is not the spindle's. The
  frequency says one force, the sensor another; neither is trusted.
* ``no_contact``: the estimate is below ``contact_threshold_n``; in the air the estimate is only
  "about zero", and the low-pass is as good.
* ``lateral_motion``: the low-passed lateral wrist force ``|(fx, fy)|`` exceeds
  ``lateral_max_n``, the largest seen in training (plus margin): feed forces change the spindle
  load the model never saw.

``warming_up`` is reported until the window is full. The first failing check, in the order
above, is the reason; ``ok`` otherwise. The documented safe fallback (used by the node) is the
low-passed wrist force minus the learned bias (fused models) or the tare offset (others).
"""

import dataclasses
import math

import numpy as np

from grinding_force_estimator import settings
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ
from grinding_force_estimator.estimator.features import band_edges_hz
from grinding_force_estimator.estimator.filters import FT_LOWPASS_HZ, LowPassFilter
from grinding_force_estimator.settings import setting

#: Below this estimate the tool is not in contact [N]: the validity monitor's no_contact and
#: the tare's contact rule (fused models: at least their in-air level plus a margin).
CONTACT_THRESHOLD_N = 0.3
REASONS = ('ok', 'warming_up', 'spindle_out_of_range', 'implausible', 'no_contact',
           'lateral_motion')


@dataclasses.dataclass(frozen=True)
class ValidityConfig:
    """Thresholds of the checks (taken from the model's training metadata when present)."""

    spindle_hz_min: float = setting(0.0, 'Lowest dominant frequency seen in training [Hz]',
                                    low=0.0, node=False, cli=False)
    spindle_hz_max: float = setting(math.inf, 'Highest dominant frequency seen in training '
                                    '[Hz]', low=0.0, allow_inf=True, node=False, cli=False)
    frequency_margin_hz: float = setting(15.0, 'Tolerance around the trained spindle range '
                                         '[Hz]', low=0.0, node=False, cli=False)
    contact_threshold_n: float = setting(CONTACT_THRESHOLD_N, 'Below this estimate: no '
                                         'contact [N]', node=False, cli=False)
    lateral_max_n: float = setting(math.inf, 'Largest low-passed |(fx, fy)| in training [N]',
                                   low=0.0, allow_inf=True, node=False, cli=False)
    lateral_margin_n: float = setting(0.5, 'Tolerance on the lateral force [N]', low=0.0,
                                      node=False, cli=False)
    lateral_cutoff_hz: float = setting(FT_LOWPASS_HZ, 'Low-pass of the lateral force: the '
                                       'one lateral_max_n was measured with [Hz]', low=0.01,
                                       node=False, cli=False)

    def __post_init__(self):
        settings.validate(self)
        if self.spindle_hz_min > self.spindle_hz_max:
            raise ConfigError(f'ValidityConfig spindle range [{self.spindle_hz_min}, '
                              f'{self.spindle_hz_max}] is empty')

    @classmethod
    def from_training(cls, training, **overrides):
        """Thresholds from a model's ``meta['training']`` (keys ``spindle_hz_range`` [Hz],
        ``lateral_max_n`` [N] and ``lateral_cutoff_hz`` [Hz], the low-pass it was measured
        with); missing keys leave the check open."""
        kw = {}
        rng = (training or {}).get('spindle_hz_range')
        if rng:
            kw['spindle_hz_min'], kw['spindle_hz_max'] = float(rng[0]), float(rng[1])
        if (training or {}).get('lateral_max_n') is not None:
            kw['lateral_max_n'] = float(training['lateral_max_n'])
        if (training or {}).get('lateral_cutoff_hz') is not None:
            kw['lateral_cutoff_hz'] = float(training['lateral_cutoff_hz'])
        kw.update(overrides)
        return cls(**kw)


def dominant_bands(feats):
    """Index into the kept bands of the band with the most log energy summed over the frames:
    ``feats`` ``[shape=(..., 17, 45)]`` -> int ``[shape=(...)]`` (the batch form of
    :meth:`ValidityMonitor.update`'s, bit for bit the same reduction)."""
    return np.add.reduce(np.asarray(feats), axis=-2).argmax(axis=-1)


def dominant_frequency_hz(feats, feature_config):
    """Centre frequency [Hz] of the kept mel band with the most mean log energy.

    ``feats``: log-mel features ``[shape=(..., 17, 45)]`` (representation 'ms'). Returns
    ``[shape=(...)]``. Resolution: the band spacing (6-9 Hz at the default settings).
    """
    if feature_config.representation != 'ms':
        raise ConfigError('dominant_frequency_hz needs log-mel features (representation '
                          f"'ms'), got {feature_config.representation!r}")
    centres = band_edges_hz(feature_config)[feature_config.kept_bands, 1]
    return centres[dominant_bands(feats)]


_CODE = {name: i for i, name in enumerate(REASONS)}


class ValidityMonitor:
    """Validity of an estimate; see the module docstring for the checks. :meth:`update` per
    sample (the node), :meth:`lateral_many` + :meth:`reasons_many` for a chunk (replay):
    the same reasons, tested.

    Each check's bounds are inclusive of the trained range: a dominant frequency ``f`` is in
    range when ``spindle_hz_min - frequency_margin_hz <= f <= spindle_hz_max +
    frequency_margin_hz``; ``implausible`` when ``deviation > plausibility_n``; ``no_contact``
    when ``estimate < contact_threshold_n``; ``lateral_motion`` when the low-passed lateral
    force ``> lateral_max_n + lateral_margin_n``. The lateral force is low-passed at the
    config's ``lateral_cutoff_hz`` [Hz], the cut-off its training bound was measured with
    (whatever the node's pass-through low-pass is).
    """

    def __init__(self, config=ValidityConfig(), feature_config=None,
                 sample_rate_hz=SAMPLE_RATE_HZ):
        self.config = config
        self.feature_config = feature_config
        self._centres = None
        if feature_config is not None and feature_config.representation == 'ms':
            self._centres = band_edges_hz(feature_config)[feature_config.kept_bands, 1]
            self._centre_list = self._centres.tolist()
            self._sum = np.empty(self._centres.size)
        self._lateral = LowPassFilter(config.lateral_cutoff_hz, sample_rate_hz)
        c = config
        self._f_lo = c.spindle_hz_min - c.frequency_margin_hz
        self._f_hi = c.spindle_hz_max + c.frequency_margin_hz
        self._lat_hi = c.lateral_max_n + c.lateral_margin_n
        self.reset()

    @property
    def lateral_cutoff_hz(self):
        """Cut-off of the lateral force's low-pass [Hz]."""
        return self._lateral.cutoff_hz

    def reset(self):
        """Forget the lateral low-pass state and the last result."""
        self._lateral.reset()
        self.reason = 'warming_up'
        self.frequency_hz = math.nan

    @property
    def valid(self):
        """True when the last :meth:`update` found nothing wrong."""
        return self.reason == 'ok'

    def update(self, estimate_n, feats=None, fx=0.0, fy=0.0, deviation_n=None,
               plausibility_n=math.inf, fresh=True):
        """Check one sample. ``estimate_n`` [N] (None while warming up); ``feats`` the window's
        log-mel features (None: frequency check skipped); ``fx``, ``fy`` wrist force [N];
        ``deviation_n`` the disagreement of the MS estimate and the tared low-pass [N] (None:
        not checked) against ``plausibility_n`` [N]. ``fresh=False``: ``feats`` are those of
        the last call that had features, unchanged (a held estimate's): their frequency is
        not computed again.

        Returns the reason string (``'ok'`` when valid).
        """
        lateral = self._lateral.update(math.hypot(fx, fy))
        if estimate_n is None:
            self.reason = 'warming_up'
            return 'warming_up'
        if feats is not None and self._centres is not None:
            if fresh or self.frequency_hz != self.frequency_hz:
                np.add.reduce(feats, axis=0, out=self._sum)
                self.frequency_hz = self._centre_list[self._sum.argmax()]
            f = self.frequency_hz
            if not self._f_lo <= f <= self._f_hi:
                self.reason = 'spindle_out_of_range'
                return self.reason
        if deviation_n is not None and deviation_n > plausibility_n:
            self.reason = 'implausible'
        elif estimate_n < self.config.contact_threshold_n:
            self.reason = 'no_contact'
        elif lateral > self._lat_hi:
            self.reason = 'lateral_motion'
        else:
            self.reason = 'ok'
        return self.reason

    def lateral_many(self, fx, fy):
        """The low-passed lateral force [N] ``[shape=(n,)]`` of :meth:`update` over ``fx``,
        ``fy`` ``[shape=(n,)]`` [N], continuing (and advancing) the filter's state."""
        hyp = np.fromiter(map(math.hypot, fx.tolist(), fy.tolist()), np.float64, fx.size)
        return self._lateral.update_many(hyp)

    def reasons_many(self, estimate_n, band, lateral_n, deviation_n, plausibility_n):
        """:meth:`update`'s reasons as codes (indices into :data:`REASONS`) ``[shape=(n,)]``:
        ``estimate_n`` [N] (NaN: warming up), ``band`` the :func:`dominant_bands` index (< 0:
        no features), ``lateral_n`` from :meth:`lateral_many` [N], ``deviation_n`` [N] (NaN:
        not checked), all ``[shape=(n,)]``; ``plausibility_n`` [N]."""
        n = estimate_n.shape[0]
        code = np.full(n, _CODE['ok'], np.int64)
        with np.errstate(invalid='ignore'):
            checks = [(np.isnan(estimate_n), 'warming_up')]
            if self._centres is not None:
                f = self._centres[np.maximum(band, 0)]
                checks.append(((band >= 0) & ~((self._f_lo <= f) & (f <= self._f_hi)),
                               'spindle_out_of_range'))
            checks += [(deviation_n > plausibility_n, 'implausible'),
                       (estimate_n < self.config.contact_threshold_n, 'no_contact'),
                       (lateral_n > self._lat_hi, 'lateral_motion')]
        decided = np.zeros(n, bool)
        for mask, name in checks:       # the first failing check is the reason
            code[mask & ~decided] = _CODE[name]
            decided |= mask
        if n:
            self.reason = REASONS[code[-1]]
            has = np.flatnonzero(band >= 0) if self._centres is not None else ()
            if len(has):
                self.frequency_hz = float(self._centres[band[has[-1]]])
        return code
