"""The fused estimator's settings: :class:`FusionConfig` (every rule of
:mod:`~grinding_force_estimator.estimator.fusion`'s observer, with its default, range and
description) and how a trained MS model's facts give them (:func:`config_from_training`: the
deadbands from its validation RMSE, the tuned steadiness and settling, in-air learning)."""

import dataclasses
import math

import numpy as np

from grinding_force_estimator import settings
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ
from grinding_force_estimator.settings import setting

#: The learning gate's floor [N]: the bias learns in contact only above this MS estimate (a
#: trained model's gate: this or its in-air level plus a margin, ``training.facts``). Higher than
#: the validity monitor's no-contact threshold (``diagnosis.CONTACT_THRESHOLD_N``): learning
#: wants a clear contact, the no-contact reason only the absence of one.
CONTACT_GATE_N = 0.5
#: Offset deadband = this many times the MS model's validation RMSE [N] (see
#: :func:`offset_deadband_from_validation`).
DEADBAND_PER_VAL_RMSE = 4.0
#: The same for an MS model trained with the spectral shift (its validation RMSE is mostly
#: per-trial friction bias); how 4 and 2 were measured: docs/drift.md.
DEADBAND_PER_VAL_RMSE_SHIFTED = 2.0

#: The MS schedule of the shipped fused model (``FusionConfig.ms_every``, ``ms_delay``): one
#: estimate per hop (the spectrogram moves on by one frame), its work spread over 16
#: samples. Chosen on the development seed of experiments.drift (docs/drift.md): for the
#: shipped model within 0.001 N of every-sample estimates; a model whose in-air MS reading
#: sits at the air threshold (the reproduction's Data1 model) loses air phases with it, so
#: the dataclass default stays every sample and a model opts in after that check.
HOP_SCHEDULE = {'ms_every': 32, 'ms_delay': 15}


def ms_source(q, every, delay):
    """The window the MS estimate held at sample ``q`` comes from (both counted from the first
    full window after a reset; ``int`` or integer array), or -1 where none is out yet: the
    latest window ``j <= q - delay`` with ``j % every == 0`` (``FusionConfig.ms_every``,
    ``ms_delay``)."""
    src = (np.asarray(q) - delay) // every * every
    if np.ndim(q):
        return np.where(np.asarray(q) >= delay, src, -1)
    return int(src) if q >= delay else -1


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """Settings of the bias observer (stored in the fused model file). ``air_zero`` selects
    the re-calibrating observer (module docstring); off, the contact-only Kalman filter."""

    lpf_cutoff_hz: float = setting(
        5.0, 'Conventional low-pass of the wrist force: the output is it minus the bias [Hz]',
        low=0.01, high=400.0)
    slow_cutoff_hz: float = setting(
        0.5, 'Slower low-pass of the wrist force for the steadiness gate [Hz]', low=0.001,
        high=400.0)
    bias_tau_s: float = setting(
        4.0, 'Time constant of the converged contact-only bias filter [s]', low=1e-3,
        high=1e4)
    ms_sigma_n: float = setting(0.3, 'MS model error standard deviation [N]', low=1e-6,
                                high=100.0)
    initial_sigma_n: float = setting(3.0, 'Prior standard deviation of the bias [N]',
                                     low=1e-6, high=1e3)
    contact_threshold_n: float = setting(
        CONTACT_GATE_N, 'Contact-only filter: learn only above this MS estimate [N]',
        low=-1e3, high=1e3)
    steady_band_n: float = setting(
        0.3, 'Learn only while |5 Hz low-pass - slow low-pass| is below this [N]', low=1e-6,
        high=1e3)
    air_margin_n: float = setting(
        0.3, 'Contact-only filter: contact = MS estimate above its tared in-air level + this '
        '[N]', low=0.0, high=1e3)
    force_min_n: float = setting(
        -math.inf, 'Trained force range, low end: no learning from MS estimates below [N]',
        allow_inf=True)
    force_max_n: float = setting(
        math.inf, 'Trained force range, high end: no learning from MS estimates above [N]',
        allow_inf=True)
    sample_rate_hz: float = setting(SAMPLE_RATE_HZ, 'Input rate [Hz]', low=1.0, high=1e5)
    settle_samples: int = setting(
        1, 'Contact-only filter: consecutive gate-open samples before the first learning; '
        'they form one averaged update [samples]', low=1, high=10_000_000)
    offset_deadband_n: float = setting(
        0.0, 'Contact-only filter: learned deviations from the trusted zero below this are '
        'not applied, above 2x in full [N]', low=0.0, high=1e3)
    air_learning_max_n: float = setting(
        -math.inf, 'Contact-only filter: also learn while the MS estimate is at most this '
        '(-inf: never) [N]', allow_inf=True)
    offset_fade_s: float = setting(
        0.2, 'Contact-only filter: a change of the offset decision fades over this time: the '
        "5 Hz low-pass's settling time, so no faster than a real step [s]", low=0.0,
        high=1e3)
    air_zero: bool = setting(
        False, 'Re-calibrate online: re-zero in every air phase, re-fit the MS law at each '
        'touch-down, track drift in contact with a rate state (module docstring)')
    air_ms_max_n: float = setting(
        0.2, 'Air = MS estimate at most this: the spindle free-running (the in-air MS model '
        'reads about 0 N there, 0.5 N of contact about 0.4 N) [N]', low=-1e3, high=1e3)
    air_ms_hysteresis_n: float = setting(
        0.2, 'An air phase lasts until the MS estimate exceeds air_ms_max_n + this: an MS '
        'model reads the free-running spindle a few tenths of a newton off in some trials; '
        'a touch-down ends the phase through the low-pass jump (air_jump_n) anyway [N]',
        low=0.0, high=1e3)
    air_jump_n: float = setting(
        0.2, 'In the air, the low-pass leaving the air mean by more than this is a touch-down '
        'the 512 ms MS window has not seen yet: the air phase ends [N]', low=1e-3, high=1e3)
    air_guard_s: float = setting(
        0.15, 'The last samples of an air phase this long are not used for its zero (a '
        'touch-down begins before the jump is seen) [s]', low=0.0, high=10.0)
    air_min_s: float = setting(
        0.2, 'An air phase gives a zero only after this much usable air [s]', low=0.001,
        high=60.0)
    refit_s: float = setting(
        1.5, 'Steady contact after a zero that labels the MS law scale (low-pass minus the '
        'fresh zero against the MS estimate) [s]', low=0.001, high=600.0)
    refit_min_n: float = setting(
        0.5, 'Re-fit the law only at forces above this: below, the scale is noise [N]',
        low=0.0, high=1e3)
    scale_min: float = setting(
        0.5, 'Lowest re-fitted law scale (MS estimate / force; friction 0.3 on a 0.5 law: '
        '0.6) [-]', low=0.01, high=100.0)
    scale_max: float = setting(
        2.0, 'Highest re-fitted law scale [-]', low=0.01, high=100.0)
    track_tau_s: float = setting(
        10.0, 'Time constant of the in-contact drift tracker (critically damped, bias and '
        'rate): a ramp is followed without lag, MS noise averaged over this [s]', low=0.01,
        high=1e4)
    track_deadband_n: float = setting(
        0.0, 'The tracker moves the bias only by the part of its smoothed disagreement beyond '
        'this: what the MS estimate cannot tell from its own error (0: every disagreement) '
        '[N]', low=0.0, high=1e3)
    track_fresh_deadband_n: float = setting(
        0.0, 'The deadband right after a zero, relaxing to track_deadband_n with '
        'track_fresh_s: a fresh zero leaves the sensor accurate (drift grows with time), so '
        'early in a contact the MS wander is the likelier cause of a disagreement (0: the '
        'constant track_deadband_n) [N]', low=0.0, high=1e3)
    track_fresh_s: float = setting(
        8.0, 'Time constant of that relaxation, from the last zero, with a drift rate '
        'uncertain by one 1 s air phase\'s slope (0.0093 N/s); a better-known rate slows it by '
        'the ratio, to no less than half (fusion.BiasObserver.rate_sigma, '
        'fusion.TRACK_PACE_MIN) [s]', low=0.01, high=1e5)
    track_smooth_s: float = setting(
        2.0, 'Time constant of the disagreement average the deadband is applied to (0: none) '
        '[s]', low=0.0, high=1e3)
    max_rate_n_per_s: float = setting(
        0.3, 'Largest drift rate the tracker believes [N/s]', low=0.0, high=100.0)
    ms_every: int = setting(
        1, 'A new MS estimate every this many samples, held in between; it must divide the '
        'features\' hop. 1: every sample (each window\'s estimate in its own sample); the hop '
        '(32, HOP_SCHEDULE): the spectrogram moves on by one frame per estimate, so one frame '
        'is new; the bias and the output still move every sample [samples]', low=1,
        high=4096)
    ms_delay: int = setting(
        0, 'Samples from a scheduled window\'s end to its MS estimate: the features and the '
        'network of one window are spread over these samples plus one, so that no sample '
        'carries all of it (0: in the window\'s own sample); below ms_every [samples]',
        low=0, high=4095)

    def __post_init__(self):
        settings.validate(self)
        if self.lpf_cutoff_hz >= self.sample_rate_hz / 2:
            raise ConfigError(f'FusionConfig.lpf_cutoff_hz={self.lpf_cutoff_hz!r}: must be '
                              'below Nyquist')
        if self.force_min_n >= self.force_max_n:
            raise ConfigError(f'FusionConfig force range [{self.force_min_n}, '
                              f'{self.force_max_n}] is empty')
        s = self.settle_samples
        if s > 10 * self.sample_rate_hz:
            raise ConfigError(f'FusionConfig.settle_samples={s!r}: must be an integer in '
                              f'[1, {10 * self.sample_rate_hz:g}] (at most 10 s)')
        if self.scale_min > self.scale_max:
            raise ConfigError(f'FusionConfig scale range [{self.scale_min}, '
                              f'{self.scale_max}] is empty')
        if self.ms_delay >= self.ms_every:
            raise ConfigError(f'FusionConfig.ms_delay={self.ms_delay!r}: must be below '
                              f'ms_every ({self.ms_every}), one window\'s work done before '
                              'the next one starts')
        if self.air_zero and self.offset_deadband_n > 0:
            raise ConfigError(f'FusionConfig.offset_deadband_n={self.offset_deadband_n!r}: '
                              'the re-calibrating observer (air_zero) applies every bias')

    def to_dict(self):
        """JSON-serialisable dict (infinite bounds become None)."""
        return settings.to_dict(self)

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f'unknown fusion config keys {unknown}')
        data = dict(data)
        for key, inf in (('force_min_n', -math.inf), ('force_max_n', math.inf),
                         ('air_learning_max_n', -math.inf)):
            if key in data and data[key] is None:
                data[key] = inf
        return cls(**data)


def offset_deadband_from_validation(val_rmse_n, factor=DEADBAND_PER_VAL_RMSE):
    """Offset deadband [N] for an MS model of validation RMSE ``val_rmse_n`` [N].

    The learned bias averages the MS error over a few seconds; if that error were entirely a
    per-trial constant, its size would be the MS RMSE. ``factor`` (4) times the validation
    RMSE bounds it with room for conditions the validation trials do not show (a false offset
    at 4 sigma of a normal per-trial error is rare), while a 2 N offset is still detected
    (full correction above ``2 d``, about 1.1 N for the Data1 CNN+MS). None or a non-positive
    RMSE gives 0 (no deadband).
    """
    if val_rmse_n is None:
        return 0.0
    v = float(val_rmse_n)
    if not math.isfinite(v) or v <= 0:
        return 0.0
    return factor * v


#: Tuned fused settings (Data1 training/validation split only, the validation trials also
#: shifted by +-2 N in software; docs/reproduction.md): a wider steadiness band lets the bias
#: start learning before the contact phase at high forces; a short settling keeps one
#: sample's MS excursion from setting the bias.
TUNED_STEADY_BAND_N = 0.45
TUNED_SETTLE_SAMPLES = 20
#: The in-contact tracker's deadband = this times the MS model's validation RMSE [N]
#: (chosen on the development seed of experiments.drift, docs/drift.md: 0.1 N for the
#: shipped CNN+MS, whose MS-law disagreement wanders by about that over a 10 s contact).
TRACK_DEADBAND_PER_VAL_RMSE = 0.3
#: The deadband right after a zero = this times the MS model's validation RMSE [N] (0.35 N
#: for the shipped CNN+MS), relaxing to the one above with ``FusionConfig.track_fresh_s``
#: (8 s). Chosen on the development seed's full trial set (20 s contacts; docs/drift.md):
#: 0.25 / 0.35 N with 8 / 15 s all took the clean RMSE from 0.127 to 0.118-0.121 N (the
#: low-pass: 0.121 N) and thermal drift from 0.143 to 0.134-0.137 N; 0.35 N with 8 s cost
#: the 60 s contact with drift least (0.363 against 0.356 N).
TRACK_FRESH_DEADBAND_PER_VAL_RMSE = 1.05
#: In-air learning of an MS model trained with in-air windows (``training.air_windows``): its
#: estimate at most this means "in the air" [N], where it is as trained as in contact.
AIR_LEARNING_MAX_N = 0.2


def config_from_training(training, sample_rate_hz=SAMPLE_RATE_HZ, **overrides):
    """The :class:`FusionConfig` for an MS model from its ``meta['training']`` facts.

    Force range: ``label_min_n`` .. ``label_max_n`` (unbounded where missing); offset
    deadband: :func:`offset_deadband_from_validation` of ``val_rmse`` (factor
    :data:`DEADBAND_PER_VAL_RMSE_SHIFTED` for a model trained with ``shift_bands``);
    steadiness band and settling: :data:`TUNED_STEADY_BAND_N`, :data:`TUNED_SETTLE_SAMPLES`;
    a model trained with in-air windows (``air_windows`` true) also learns in the air
    (``air_learning_max_n`` = :data:`AIR_LEARNING_MAX_N`): it reads about 0 N there, so
    ``y_lp - y_ms`` is the sensor's offset as well as in contact. ``overrides``: any other
    :class:`FusionConfig` field (e.g. ``contact_threshold_n``).
    """
    training = training if isinstance(training, dict) else {}

    def num(key, default):
        v = training.get(key)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        return float(v) if ok else default

    if training.get('air_windows') is True:     # reads ~0 N in the air: re-calibrate online
        kw = dict(sample_rate_hz=sample_rate_hz, steady_band_n=TUNED_STEADY_BAND_N,
                  air_zero=True, force_min_n=num('label_min_n', -math.inf),
                  force_max_n=num('label_max_n', math.inf),
                  track_deadband_n=TRACK_DEADBAND_PER_VAL_RMSE * num('val_rmse', 0.0),
                  track_fresh_deadband_n=TRACK_FRESH_DEADBAND_PER_VAL_RMSE
                  * num('val_rmse', 0.0))
        kw.update(overrides)
        return FusionConfig(**kw)
    kw = dict(sample_rate_hz=sample_rate_hz, steady_band_n=TUNED_STEADY_BAND_N,
              settle_samples=TUNED_SETTLE_SAMPLES,
              offset_deadband_n=offset_deadband_from_validation(
                  num('val_rmse', None), DEADBAND_PER_VAL_RMSE_SHIFTED
                  if num('shift_bands', 0.0) > 0 else DEADBAND_PER_VAL_RMSE),
              force_min_n=num('label_min_n', -math.inf),
              force_max_n=num('label_max_n', math.inf),
              air_learning_max_n=AIR_LEARNING_MAX_N if training.get('air_windows') is True
              else -math.inf)
    kw.update(overrides)
    return FusionConfig(**kw)
