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

from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.features import band_edges_hz
from grinding_force_estimator.estimator.filters import LowPassFilter

REASONS = ('ok', 'warming_up', 'spindle_out_of_range', 'implausible', 'no_contact',
           'lateral_motion')


@dataclasses.dataclass(frozen=True)
class ValidityConfig:
    """Thresholds of the checks (taken from the model's training metadata when present)."""

    spindle_hz_min: float = 0.0          #: lowest dominant frequency seen in training [Hz]
    spindle_hz_max: float = math.inf     #: highest dominant frequency seen in training [Hz]
    frequency_margin_hz: float = 15.0    #: tolerance around the trained range [Hz]
    contact_threshold_n: float = 0.3     #: below this estimate: no contact [N]
    lateral_max_n: float = math.inf      #: largest low-passed |(fx, fy)| in training [N]
    lateral_margin_n: float = 0.5        #: tolerance on the lateral force [N]

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                raise ConfigError(f'ValidityConfig.{f.name}={v!r}: must be a number')
        if self.spindle_hz_min > self.spindle_hz_max:
            raise ConfigError(f'ValidityConfig spindle range [{self.spindle_hz_min}, '
                              f'{self.spindle_hz_max}] is empty')
        for name in ('frequency_margin_hz', 'lateral_margin_n', 'lateral_max_n'):
            if getattr(self, name) < 0:
                raise ConfigError(f'ValidityConfig.{name}={getattr(self, name)!r}: must be >= 0')

    @classmethod
    def from_training(cls, training, **overrides):
        """Thresholds from a model's ``meta['training']`` (keys ``spindle_hz_range`` [Hz],
        ``lateral_max_n`` [N]); missing keys leave the check open."""
        kw = {}
        rng = (training or {}).get('spindle_hz_range')
        if rng:
            kw['spindle_hz_min'], kw['spindle_hz_max'] = float(rng[0]), float(rng[1])
        if (training or {}).get('lateral_max_n') is not None:
            kw['lateral_max_n'] = float(training['lateral_max_n'])
        kw.update(overrides)
        return cls(**kw)


def dominant_frequency_hz(feats, feature_config):
    """Centre frequency [Hz] of the kept mel band with the most mean log energy.

    ``feats``: log-mel features ``[shape=(..., 17, 45)]`` (representation 'ms'). Returns
    ``[shape=(...)]``. Resolution: the band spacing (6-9 Hz at the default settings).
    """
    if feature_config.representation != 'ms':
        raise ConfigError('dominant_frequency_hz needs log-mel features (representation '
                          f"'ms'), got {feature_config.representation!r}")
    centres = band_edges_hz(feature_config)[feature_config.kept_bands, 1]
    return centres[np.argmax(np.asarray(feats).mean(axis=-2), axis=-1)]


class ValidityMonitor:
    """Per-sample validity of an estimate; see the module docstring for the checks."""

    def __init__(self, config=ValidityConfig(), feature_config=None, lateral_cutoff_hz=5.0,
                 sample_rate_hz=1000.0):
        self.config = config
        self.feature_config = feature_config
        self._centres = None
        if feature_config is not None and feature_config.representation == 'ms':
            self._centres = band_edges_hz(feature_config)[feature_config.kept_bands, 1]
        self._lateral = LowPassFilter(lateral_cutoff_hz, sample_rate_hz)
        self.reset()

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
               plausibility_n=math.inf):
        """Check one sample. ``estimate_n`` [N] (None while warming up); ``feats`` the window's
        log-mel features (None: frequency check skipped); ``fx``, ``fy`` wrist force [N];
        ``deviation_n`` the disagreement of the MS estimate and the tared low-pass [N] (None:
        not checked) against ``plausibility_n`` [N].

        Returns the reason string (``'ok'`` when valid).
        """
        c = self.config
        lateral = self._lateral.update(math.hypot(fx, fy))
        if estimate_n is None:
            self.reason = 'warming_up'
            return self.reason
        if feats is not None and self._centres is not None:
            f = float(self._centres[int(np.argmax(feats.mean(axis=0)))])
            self.frequency_hz = f
            if not (c.spindle_hz_min - c.frequency_margin_hz <= f
                    <= c.spindle_hz_max + c.frequency_margin_hz):
                self.reason = 'spindle_out_of_range'
                return self.reason
        if deviation_n is not None and deviation_n > plausibility_n:
            self.reason = 'implausible'
        elif estimate_n < c.contact_threshold_n:
            self.reason = 'no_contact'
        elif lateral > c.lateral_max_n + c.lateral_margin_n:
            self.reason = 'lateral_motion'
        else:
            self.reason = 'ok'
        return self.reason
