"""The fused estimator: accurate low-pass force with a bias learned from the drift-free MS model.

The wrist sensor's low-passed force ``y_lp`` [N] is accurate but carries the sensor's drift,
hysteresis and offset error ``b`` (slow); the MS model's estimate ``y_ms`` [N] is drift-free but
noisier and lags (512 ms window, spindle inertia). A scalar Kalman filter with a random-walk
bias state learns ``b`` from ``z = y_lp - y_ms`` while the contact is steady, and the output is
``y_lp - b_hat``:

    predict:  P += q
    update:   K = P / (P + r);  b += K (z - b);  P *= 1 - K      (only when the gate is open)

``r`` is the MS model's error variance (inflated for the correlation between successive
windows) and ``q`` is chosen so that the steady-state gain corresponds to ``bias_tau_s``;
``P`` starts at ``initial_sigma_n ** 2`` so that the first steady samples converge quickly.
The gate is open when the MS estimate says contact (``y_ms >= contact_threshold_n``, or above
the in-air level learned by :meth:`BiasObserver.tare` plus ``air_margin_n``), the MS estimate
lies within the trained force range, and the force is steady: the 5 Hz low-pass and a slower
0.5 Hz low-pass of the wrist force differ by less than ``steady_band_n``.

:meth:`BiasObserver.tare` (the node's ``~/tare`` service; call it with the tool in the air and
the spindle running) sets the bias so that the current low-passed reading is zero force, as an
F/T driver's tare does, and records the MS model's in-air output: a network trained on contact
windows only need not read zero in the air, and its in-air level is what "no contact" means.

The fusion state is pure Python floats so that the online stream and the batch path run the
same arithmetic (tested equal).
"""

import dataclasses
import math

from grinding_force_estimator.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """Settings of the bias observer (stored in the fused model file)."""

    lpf_cutoff_hz: float = 5.0        #: conventional low-pass of the wrist force [Hz]
    slow_cutoff_hz: float = 0.5       #: slower low-pass for the steadiness gate [Hz]
    bias_tau_s: float = 4.0           #: time constant of the converged bias observer [s]
    ms_sigma_n: float = 0.3           #: MS model error standard deviation [N]
    initial_sigma_n: float = 3.0      #: prior standard deviation of the bias [N]
    contact_threshold_n: float = 0.5  #: learn only above this MS estimate [N]
    steady_band_n: float = 0.3        #: learn only while |lp5 - lp0.5| is below this [N]
    air_margin_n: float = 0.3         #: contact = MS estimate above its tared in-air level + this
    force_min_n: float = -math.inf    #: trained force range (MS estimates outside: no learning)
    force_max_n: float = math.inf
    sample_rate_hz: float = 1000.0    #: [Hz]

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                raise ConfigError(f'FusionConfig.{f.name}={v!r}: must be a number')
        for name in ('lpf_cutoff_hz', 'slow_cutoff_hz', 'bias_tau_s', 'ms_sigma_n',
                     'initial_sigma_n', 'steady_band_n', 'sample_rate_hz'):
            if not getattr(self, name) > 0 or math.isinf(getattr(self, name)):
                raise ConfigError(f'FusionConfig.{name}={getattr(self, name)!r}: must be a '
                                  'finite number > 0')
        if self.lpf_cutoff_hz >= self.sample_rate_hz / 2:
            raise ConfigError(f'FusionConfig.lpf_cutoff_hz={self.lpf_cutoff_hz!r}: must be '
                              'below Nyquist')
        if self.force_min_n >= self.force_max_n:
            raise ConfigError(f'FusionConfig force range [{self.force_min_n}, '
                              f'{self.force_max_n}] is empty')

    def to_dict(self):
        """JSON-serialisable dict (infinite bounds become None)."""
        d = dataclasses.asdict(self)
        for k in ('force_min_n', 'force_max_n'):
            if math.isinf(d[k]):
                d[k] = None
        return d

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f'unknown fusion config keys {unknown}')
        data = dict(data)
        if data.get('force_min_n') is None:
            data['force_min_n'] = -math.inf
        if data.get('force_max_n') is None:
            data['force_max_n'] = math.inf
        return cls(**data)


class BiasObserver:
    """The scalar Kalman filter of the module docstring; one :meth:`update` per sample."""

    #: Reasons the gate is closed (reported by :attr:`state`).
    STATES = ('learning', 'warming_up', 'no_contact', 'out_of_range', 'unsteady')

    def __init__(self, config=FusionConfig(), initial_bias_n=0.0):
        self.config = config
        # steady-state gain of a random-walk KF: K ~ sqrt(q / r) for small K
        k_inf = 1.0 / (config.bias_tau_s * config.sample_rate_hz)
        self._r = config.ms_sigma_n ** 2
        self._q = self._r * k_inf ** 2 / (1.0 - k_inf)
        self.reset(initial_bias_n)

    def reset(self, bias_n=0.0, sigma_n=None):
        """Set the bias estimate [N] and its standard deviation [N] (default: the prior)."""
        self.bias = float(bias_n)
        s = self.config.initial_sigma_n if sigma_n is None else float(sigma_n)
        self.p = s * s
        self.state = 'warming_up'
        if not hasattr(self, 'air_level_n'):
            #: MS estimate in the air recorded by :meth:`tare` [N] (None: not tared)
            self.air_level_n = None

    def tare(self, y_lp, y_ms=None):
        """Zero force now (tool in the air): bias = the low-passed reading ``y_lp`` [N].

        ``y_ms``: the MS estimate at this moment [N], recorded as the in-air level (None keeps
        the previous one). The bias is then trusted as a measurement of the MS model's
        accuracy (standard deviation ``ms_sigma_n``).
        """
        self.reset(float(y_lp), self.config.ms_sigma_n)
        if y_ms is not None:
            self.air_level_n = float(y_ms)

    @property
    def contact_threshold_n(self):
        """The MS estimate [N] above which the tool is taken to be in contact."""
        c = self.config
        if self.air_level_n is None:
            return c.contact_threshold_n
        return max(c.contact_threshold_n, self.air_level_n + c.air_margin_n)

    @property
    def sigma_n(self):
        """Standard deviation of the bias estimate [N]."""
        return math.sqrt(self.p)

    def update(self, y_lp, y_slow, y_ms):
        """One sample: low-passed force, slow low-pass, MS estimate (None in warm-up) [N]."""
        c = self.config
        self.p += self._q
        if y_ms is None:
            self.state = 'warming_up'
        elif y_ms < self.contact_threshold_n:
            self.state = 'no_contact'
        elif not c.force_min_n <= y_ms <= c.force_max_n:
            self.state = 'out_of_range'
        elif abs(y_lp - y_slow) > c.steady_band_n:
            self.state = 'unsteady'
        else:
            self.state = 'learning'
            k = self.p / (self.p + self._r)
            self.bias += k * ((y_lp - y_ms) - self.bias)
            self.p *= 1.0 - k
        return y_lp - self.bias
