"""ImpedanceController (force law, filters, DOB, validation), ControllerConfig, PathFollower."""

import math
from pathlib import Path

import numpy as np
import pytest

from grinding_force_estimator.control import ImpedanceController, ImpedanceGains
from grinding_force_estimator.errors import ConfigError, InputError


def _plant(ctrl, steps, force_fn, p_cmd, f_cmd, mass=(1.58, 1.40, 0.80), dist=(0, 0, 0)):
    """Unit-mass-per-axis carrier: m a = u + d + contact; returns final position, u."""
    m = np.array(mass)
    p = np.zeros(3)
    v = np.zeros(3)
    ctrl.reset(p)
    u = np.zeros(3)
    for _ in range(steps):
        f = force_fn(p)
        u = ctrl.update(p, f, p_cmd, f_cmd)
        ext = np.array(dist, dtype=float)
        ext[2] += f       # contact pushes up (+z) with the pressing force
        for _ in range(10):
            a = (u + ext) / m
            v += a * 1e-4
            p += v * 1e-4
    return p, u


def test_static_force_law_one_mm_is_1p5_newton():
    k = 5e4   # contact stiffness [N/m], contact point at z = 0
    for z_mm in (-2.0, 0.0, 1.0):
        ctrl = ImpedanceController()
        p_cmd = np.array([0.0, 0.0, z_mm * 1e-3])
        p, _ = _plant(ctrl, 3000, lambda p: max(0.0, -k * p[2]), p_cmd, 3.5,
                      dist=(0, 0, -7.85))
        f = -k * p[2]
        # F = F_cmd + 1.5 N/mm (p - p_cmd) exactly at the actual tool position p
        assert f == pytest.approx(3.5 + 1500.0 * (p[2] - p_cmd[2]), abs=1e-3)
        # and relative to the contact point within the contact compliance (3 %)
        assert f == pytest.approx(3.5 - 1.5 * z_mm, rel=0.04)


def test_dob_rejects_constant_disturbance():
    ctrl = ImpedanceController()
    p_cmd = np.array([0.001, -0.002, 0.003])
    p, u = _plant(ctrl, 4000, lambda p: 0.0, p_cmd, 0.0, dist=(5.0, -3.0, -7.85))
    # x, y: no force term, the DOB cancels the disturbance: no steady-state error
    assert p[0] == pytest.approx(0.001, abs=2e-6)
    assert p[1] == pytest.approx(-0.002, abs=2e-6)
    assert u[0] == pytest.approx(-5.0, abs=1e-3)
    assert u[2] == pytest.approx(7.85, abs=1e-3)
    # z in air: Kp (p_cmd - p) + Kf (0 - 0) = 0; overdamped, tau = Kd / Kp = 0.8 s, so after
    # 4 s about 1 % of the 3 mm is left
    assert p[2] == pytest.approx(0.003, abs=5e-5)


def test_derivative_filter_is_first_order_10hz():
    g = ImpedanceGains()
    ctrl = ImpedanceController(g)
    ctrl.reset(np.zeros(3))
    v = 0.01   # constant velocity [m/s]
    out = []
    for k in range(1, 200):
        ctrl.update(np.array([0.0, 0.0, v * k * 1e-3]), 0.0, np.zeros(3), 0.0)
        out.append(ctrl.velocity[2])
    a = math.exp(-2 * math.pi * 10.0 * 1e-3)
    expect = v * (1 - a ** np.arange(1, 200))
    np.testing.assert_allclose(out, expect, rtol=1e-9, atol=1e-12)
    # -3 dB near 10 Hz: after one time constant (15.9 ms) 63 %
    assert out[15] / v == pytest.approx(1 - math.exp(-16 / 15.9), abs=0.02)


def test_reset_restarts_the_velocity_filter_at_rest():
    """After a reset the filtered velocity starts again from 0 m/s (not from the last value,
    not from the first raw derivative): the same ramp gives the same velocities."""
    ctrl = ImpedanceController()

    def ramp(z0):
        ctrl.reset(np.array([0.0, 0.0, z0]))
        out = []
        for k in range(1, 30):
            ctrl.update(np.array([0.0, 0.0, z0 + 0.02 * k * 1e-3]), 0.0, np.zeros(3), 0.0)
            out.append(ctrl.velocity[2])
        return out
    first = ramp(0.0)
    assert first[0] == pytest.approx(0.02 * (1 - math.exp(-2 * math.pi * 10.0 * 1e-3)))
    ctrl.update(np.array([0.0, 0.0, 0.5]), 0.0, np.zeros(3), 0.0)     # a big jump, then reset
    assert ctrl.velocity[2] > 1.0
    assert ramp(0.001) == pytest.approx(first, rel=1e-9, abs=1e-15)


def test_output_finite_and_clamped():
    ctrl = ImpedanceController(ImpedanceGains(actuator_limit_n=50.0))
    ctrl.reset(np.zeros(3))
    u = ctrl.update(np.array([1e6, -1e6, 1e9]), 1e12, np.zeros(3), 0.0)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 50.0)
    for bad in ([np.nan, 0, 0], [0, np.inf, 0]):
        with pytest.raises(InputError, match='position'):
            ctrl.update(np.array(bad), 0.0, np.zeros(3), 0.0)
    with pytest.raises(InputError, match='force_z'):
        ctrl.update(np.zeros(3), float('nan'), np.zeros(3), 0.0)
    with pytest.raises(InputError, match='force_command_z'):
        ctrl.update(np.zeros(3), 0.0, np.zeros(3), float('inf'))
    with pytest.raises(InputError, match='position_command'):
        ctrl.update(np.zeros(3), 0.0, np.zeros(2), 0.0)


@pytest.mark.parametrize('kw, match', [
    ({'kp': (700.0, 700.0)}, r'ImpedanceGains.kp=\(700.0, 700.0\): must have 3 values'),
    ({'kd': (70.0, -1.0, 120.0)}, r'ImpedanceGains.kd\[1\]=-1.0: must be >= 0.0'),
    ({'inertia': (1.0, 0.0, 1.0)}, r'ImpedanceGains.inertia\[1\]=0.0: must be >= 1e-06'),
    ({'kf': (0.0, 0.0, 0.0)}, r'ImpedanceGains.kf=.*the z force gain kf\[2\] must be > 0'),
    ({'derivative_cutoff_hz': 600.0}, 'derivative_cutoff_hz=600.0 must be below'),
    ({'dob_cutoff_hz': -1.0}, r'ImpedanceGains.dob_cutoff_hz=-1.0: must be >= 0.001'),
    ({'period_s': float('nan')}, r'ImpedanceGains.period_s=nan: must be a finite number'),
    ({'actuator_limit_n': 0.0}, r'ImpedanceGains.actuator_limit_n=0.0: must be >= 0.001'),
    ({'kp': 'abc'}, r"ImpedanceGains.kp='abc': must be a list of numbers"),
])
def test_bad_gains_raise_config_error(kw, match):
    with pytest.raises(ConfigError, match=match):
        ImpedanceGains(**kw)


def test_defaults_are_the_papers():
    g = ImpedanceGains()
    assert g.kp == (700.0, 700.0, 150.0) and g.kd == (70.0, 70.0, 120.0)
    assert g.kf == (0.0, 0.0, 0.1) and g.inertia == (1.58, 1.40, 0.80)
    assert g.newton_per_metre_z == pytest.approx(1500.0)


# ----- ControllerConfig: the node's parameters, once
#: The impedance_controller node's parameters as they were declared before they moved into
#: ControllerConfig: (name, default, float range, read-only, choices). Pinned: a change here is
#: a change of the node's interface.
NODE_PARAMETERS = [
    ('force_source', 'estimate', None, True, ('estimate', 'raw')),
    ('raw_lowpass_hz', 5.0, (0.1, 400.0), True, None),
    ('kp', [700.0, 700.0, 150.0], None, True, None),
    ('kd', [70.0, 70.0, 120.0], None, True, None),
    ('kf', [0.0, 0.0, 0.1], None, True, None),
    ('inertia', [1.58, 1.40, 0.80], None, True, None),
    ('derivative_cutoff_hz', 10.0, (0.1, 400.0), True, None),
    ('dob_cutoff_hz', 30.0, (0.1, 400.0), True, None),
    ('period', 0.001, (1e-4, 0.1), True, None),
    ('actuator_limit_n', 200.0, (0.1, 5000.0), True, None),
    ('force_limit_n', 30.0, (0.1, 1000.0), True, None),
    ('watchdog_timeout', 0.015, (0.001, 10.0), True, None),
    ('watchdog_clock', 'stamps', None, True, ('stamps', 'wall')),
    ('max_input_age', 0.01, (0.001, 10.0), True, None),
    ('late_window', 1.0, (0.01, 60.0), True, None),
    ('max_late_fraction', 0.25, (0.0, 1.0), True, None),
    ('max_speed', 0.05, (1e-6, 10.0), True, None),
    ('velocity_limit', 0.1, (1e-4, 100.0), True, None),
    ('velocity_limit_time', 0.02, (0.0, 1.0), True, None),
    ('max_position_error', 0.02, (1e-4, 10.0), True, None),
    ('approach_gap', 0.0005, (0.0, 0.5), True, None),
    ('workspace_low', [-0.5, -0.5, -0.05], None, True, None),
    ('workspace_high', [0.5, 0.5, 0.5], None, True, None),
    ('hold_bandwidth', 6.0, (0.5, 100.0), True, None),
    ('retract_distance', 0.005, (0.0, 0.5), True, None),
    ('feed_rate', 0.005, (1e-6, 1.0), False, None),
    ('force_command', 0.0, (0.0, 1000.0), True, None),
    ('diagnostics_period', 1.0, (0.05, 60.0), True, None),
]


def _node_parameters():
    from grinding_force_estimator import settings
    from grinding_force_estimator.control.config import ControllerConfig
    out = []
    for name, default, spec in settings.specs(ControllerConfig):
        rng = (spec.low, spec.high) if spec.low is not None else None
        out.append((name, list(default) if isinstance(default, tuple) else default, rng,
                    spec.read_only, spec.choices))
    return out


def test_controller_config_keeps_the_node_parameters():
    from grinding_force_estimator import settings
    from grinding_force_estimator.control.config import ControllerConfig
    assert _node_parameters() == NODE_PARAMETERS
    specs = settings.specs(ControllerConfig)
    assert all(spec.description and spec.node for _, _, spec in specs)
    assert {name: spec.length for name, _, spec in specs if spec.kind is tuple} == \
        {'kp': 3, 'kd': 3, 'kf': 3, 'inertia': 3, 'workspace_low': 3, 'workspace_high': 3}


def test_controller_config_yaml_is_the_defaults():
    import yaml
    text = (Path(__file__).resolve().parent.parent / 'config' /
            'impedance_controller.yaml').read_text()
    params = yaml.safe_load(text)['/**']['ros__parameters']
    assert params.pop('thread_priority') == 0
    assert params == {name: default for name, default, *_ in NODE_PARAMETERS}


def test_controller_config_gains_and_derived_times():
    from grinding_force_estimator.control.config import ControllerConfig
    c = ControllerConfig(kp=[1.0, 2.0, 3.0], period=0.0005, actuator_limit_n=50,
                         watchdog_timeout=0.0102)
    g = c.gains()
    assert g.kp == (1.0, 2.0, 3.0) and g.period_s == 0.0005 and g.actuator_limit_n == 50.0
    assert c.kp == (1.0, 2.0, 3.0) and isinstance(c.actuator_limit_n, float)
    assert (c.period_ns, c.watchdog_timeout_ns, c.max_catch_up_periods) == (500_000,
                                                                          10_200_000, 20)
    assert ControllerConfig().max_catch_up_periods == 15
    assert ControllerConfig().gains() == ImpedanceGains()


@pytest.mark.parametrize('kw, match', [
    ({'watchdog_timeout': 0.0}, r'ControllerConfig.watchdog_timeout=0.0: must be >= 0.001'),
    ({'watchdog_timeout': 0.0009}, r'watchdog_timeout=0.0009: must be >= 0.001'),
    ({'period': float('nan')}, r'period=nan: must be a finite number'),
    ({'force_limit_n': 2000.0}, r'force_limit_n=2000.0: must be <= 1000.0'),
    ({'feed_rate': True}, 'feed_rate=True: must be a number'),
    ({'retract_distance': '5 mm'}, "retract_distance='5 mm': must be a number"),
    ({'watchdog_clock': 'gps'}, r"watchdog_clock='gps': expected one of \('stamps', "
                                r"'wall'\)"),
    ({'force_source': 'fused'}, "force_source='fused': expected one of"),
    ({'kf': (0.0, 0.0, 0.0)}, r'kf\[2\] must be > 0'),
    ({'inertia': (1.0, 1.0)}, r'inertia=\(1.0, 1.0\): must have 3 values'),
    ({'kp': (1.0, 'x', 3.0)}, r"kp\[1\]='x': must be a number"),
    ({'kd': 5.0}, r'kd=5.0: must be a list of numbers'),
    ({'derivative_cutoff_hz': 300.0, 'period': 0.005},
     'derivative_cutoff_hz=300.0 must be below the Nyquist frequency 100 Hz'),
    ({'force_source': 'raw', 'raw_lowpass_hz': 200.0, 'period': 0.005},
     r'LowPassFilter cutoff_hz=200.0: must be below Nyquist \(100.0 Hz\)'),
])
def test_controller_config_refuses_bad_parameters(kw, match):
    from grinding_force_estimator.control.config import ControllerConfig
    with pytest.raises(ConfigError, match=match):
        ControllerConfig(**kw)


def test_controller_config_edges_as_rclpy():
    """rclpy accepts a value within 1e-6 (relative) of a range's edge, and so does the
    config; the raw low-pass is only checked when the node would build it (force_source
    raw), as before."""
    from grinding_force_estimator.control.config import ControllerConfig
    assert ControllerConfig(watchdog_timeout=0.001 * (1 - 1e-7)).watchdog_timeout < 0.001
    assert ControllerConfig(retract_distance=0.0, feed_rate=1.0).feed_rate == 1.0
    ControllerConfig(force_source='estimate', raw_lowpass_hz=200.0, period=0.005)


def test_path_follower_moves_at_its_speed_and_refuses_bad_input():
    from grinding_force_estimator.control import PathFollower
    f = PathFollower([0, 0, 0], [[0.01, 0, 0], [0.01, 0.01, 0]], speed=0.01)
    assert f.advance(0.5) == pytest.approx([0.005, 0, 0])
    p = f.advance(1.0)
    assert p == pytest.approx([0.01, 0.005, 0]) and not f.done
    p = f.advance(1.0)
    assert p == pytest.approx([0.01, 0.01, 0]) and f.done
    assert PathFollower([1, 2, 3], [], 0.01).done
    with pytest.raises(ConfigError, match=r'path speed=0.0: must be a finite number > 0'):
        PathFollower([0, 0, 0], [[1, 0, 0]], 0.0)
    with pytest.raises(InputError, match='path points must be finite'):
        PathFollower([0, 0, 0], [[1, 0, float('nan')]], 0.01)
    with pytest.raises(InputError, match=r'path start must be 3 finite numbers'):
        PathFollower([0, 0], [[1, 0, 0]], 0.01)


def test_the_dob_integrates_what_the_drive_applied_not_the_commands_it_ignored():
    """A drive holding the carrier on its own (late commands, docs: control/drive.py) for
    200 ms while the law, in the air with a 3 N force command, keeps computing: blind, its DOB
    takes every ignored command for applied and winds up (measured: 7.85 -> -2.7 N, the push
    the tool got when the drive took commands again); told the drive's effort, it stays at
    the weight plus the force term. Not three finite numbers: the last command, unchanged."""
    import numpy as np
    from grinding_force_estimator.control.impedance import ImpedanceController, ImpedanceGains
    p, weight = np.zeros(3), np.array([0.0, 0.0, 7.85])
    laws = [ImpedanceController(ImpedanceGains()) for _ in range(4)]
    for law in laws:
        law.reset(p, weight)
    for _ in range(200):
        blind = laws[0].update(p, 0.0, p, 3.0)
        told = laws[1].update(p, 0.0, p, 3.0, applied=weight)
        partial = laws[2].update(p, 0.0, p, 3.0, applied=[0.0, float('nan'), 7.85])
        short = laws[3].update(p, 0.0, p, 3.0, applied=[7.85])
    assert blind[2] < weight[2] - 5.0
    assert abs(told[2] - (weight[2] - 0.1 * 3.0)) < 1e-6
    assert np.array_equal(partial, blind) and np.array_equal(short, blind)
