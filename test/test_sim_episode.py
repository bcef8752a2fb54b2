"""The one simulation episode: the loop order, the tare step, the in-air guard."""

import numpy as np
import pytest

from grinding_force_estimator.control import ImpedanceController
from grinding_force_estimator.errors import SimulationError
from grinding_force_estimator.sim.episode import Episode
from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim
from grinding_force_estimator.sim.sensor import FTSensorModel, SensorParams


def _sim(seed=3):
    return GrindingSim(GrinderParams(), seed=seed,
                       sensor=FTSensorModel(SensorParams(randomise=False), seed=seed))


def test_the_episode_is_the_control_loop_written_out():
    n, tare = 400, 50
    ep = Episode(_sim(), tare_step=tare)
    target = ep.start + np.array([0.0, 0.0, 0.002])
    got = np.array([ep.step(target, 0.0, lambda s: s.wrist[2]).wrist for _ in range(n)])
    sim, ctrl = _sim(), ImpedanceController()
    u = sim.hold_force()
    ctrl.reset(sim.step(u).position, u)
    expect = []
    for k in range(n):
        if k == tare:
            sim.tare()
        s = sim.step(u)
        u = ctrl.update(s.position, s.wrist[2], target, 0.0)
        expect.append(s.wrist)
    np.testing.assert_array_equal(got, np.array(expect))
    assert ep.k == n and ep.last.stamp_ns == s.stamp_ns
    # tared in the air at step 50: the wrist reads about zero afterwards, not before
    assert abs(got[tare + 20:tare + 60, 2].mean()) < 0.2 < abs(got[:tare, 2].mean())


def test_an_in_air_episode_refuses_a_touch():
    ep = Episode(_sim(), in_air=True, what='probe')
    down = ep.start - np.array([0.0, 0.0, 0.005])     # 5 mm below the start: into the part
    with pytest.raises(SimulationError, match=r'probe: the tool touched the workpiece at step'):
        for _ in range(3000):
            ep.step(down)
