"""The demo's scenario in this process without ROS (pure; no rclpy): :func:`run_offline`, and
:class:`OfflineRunner`, the runner :func:`grinding_force_estimator.demo.session.run_demo` uses
for ``gfe demo --offline``.

:func:`run_offline` runs the one simulation episode (:class:`~grinding_force_estimator.sim
.episode.Episode`) with the demo's commands and the estimator's pipeline in the feedback.
"""

import numpy as np

from grinding_force_estimator.demo import letter
from grinding_force_estimator.demo.config import FEEDBACKS, RunData
from grinding_force_estimator.demo.model import load
from grinding_force_estimator.errors import ConfigError


def run_offline(config, feedback, offset_n, estimator, progress=None, drift_n_per_s=0.0):
    """The same scenario without ROS: :class:`GrindingSim` + :class:`ImpedanceController` +
    the node's :class:`EstimatorPipeline` in one loop, no latency. Returns :class:`RunData`.

    ``estimator``: the loaded Estimator (as prepared by :func:`prepare_model`);
    ``offset_n`` [N] and ``drift_n_per_s`` [N/s]: added to the wrist force.z from the start.
    """
    from grinding_force_estimator.estimator.filters import LowPassFilter
    from grinding_force_estimator.estimator.pipeline import EstimatorPipeline
    from grinding_force_estimator.sim.episode import Episode
    from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim
    from grinding_force_estimator.sim.sensor import FTSensorModel, SensorParams

    if feedback not in FEEDBACKS:
        raise ConfigError(f'feedback={feedback!r}: expected one of {FEEDBACKS}')
    # held still at the start height until the sensor's tare at 0.2 s (as the node's brakes and
    # tare_at_s), then the estimator starts (in the ROS loop seconds later) and the tool lifts
    # for 1.5 s
    n_lift, k_tare = 1700, 200
    sensor = FTSensorModel(SensorParams(randomise=False), seed=config.seed)
    ep = Episode(GrindingSim(GrinderParams(), seed=config.seed, sensor=sensor),
                 tare_step=k_tare)
    pipe = EstimatorPipeline(estimator)
    lpf = LowPassFilter(5.0, 1000.0)
    path = config.path()
    p_start = ep.start
    lift_cmd = path.points[0].copy()
    commands = letter.sample_path(lift_cmd, path.points[1:], config.feed_m_per_s)
    n_path = commands.shape[0] + int(round(config.tail_s * 1000))
    n = n_lift + n_path
    stamps = np.empty(n, np.int64)
    wrist = np.empty((n, 6))
    ref = np.empty((n, 6))
    est = np.empty(n)
    fbk = np.empty(n)
    pos = np.empty((n, 3))
    spin = np.empty(n)
    f_cmd = 0.0
    for k in range(n):
        if k < n_lift:
            p_cmd = p_start if k <= k_tare else lift_cmd
        else:
            j = min(k - n_lift, commands.shape[0] - 1)
            p_cmd = commands[j]
            f_cmd = config.force_command_n

        def feedback_force(s, k=k):
            w = s.wrist.copy()
            w[2] += offset_n + drift_n_per_s * k / 1000.0
            e = pipe.step(s.stamp_ns, 'ft_sensor', tuple(w)) if k > k_tare else None
            lp = lpf.update(w[2])
            f = lp if feedback == 'conventional' or e is None else e
            wrist[k], est[k], fbk[k] = w, np.nan if e is None else e, f
            return f

        s = ep.step(p_cmd, f_cmd, feedback_force)
        stamps[k], ref[k], pos[k], spin[k] = s.stamp_ns, s.reference, s.position, s.spindle_hz
        if progress is not None and k % 5000 == 4999:
            progress((k + 1) / 1000, n / 1000)
    return RunData(stamps_ns=stamps, wrist=wrist, reference=ref, estimate=est, feedback=fbk,
                   position=pos, spindle_hz=spin, path_start_ns=int(stamps[n_lift - 1]),
                   stats={'real_time_factor': None, 'late_steps_fraction': 0.0,
                          'mode': 'offline'})


class OfflineRunner:
    """Runs each of the demo's runs with :func:`run_offline` (``gfe demo --offline``)."""

    mode = 'offline'

    def run(self, config, spec, model_file, out_dir, progress):
        """One run of ``spec`` (:func:`config.runs_for`): :class:`RunData`."""
        return run_offline(config, spec['feedback'], spec['offset_n'], load(model_file),
                           progress=None, drift_n_per_s=spec.get('drift_n_per_s', 0.0))

    def label(self, config):
        """The summary's ``mode``."""
        return self.mode

    def notes(self, config):
        """Notes the summary leads with."""
        return ['mode offline: the in-process reference loop (GrindingSim + '
                'ImpedanceController + EstimatorPipeline, no ROS, no latency); '
                'real-time factor and late steps do not apply']
