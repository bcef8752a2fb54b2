"""force_estimator over DDS, what a force controller downstream relies on: a ~/tare during
contact is refused and says why (``~/tare_force`` is the explicit override), and a saturated
input never reaches the output beyond ``saturation_n`` and leaves no trace once it is over."""

import numpy as np
import pytest

import sim_signals
from grinding_force_estimator.estimator.model_file import shipped_model_path
from grinding_force_estimator.io.cdr import decode_wrench, encode_wrench

from test_node_estimator_policy import Rig, _signal

pytestmark = pytest.mark.ros


def _call_while_streaming(ros_session, rig, client, stamps, values, i):
    """Call ``client`` while the sensor keeps streaming from sample ``i``; returns
    ``(response, next i)``."""
    from std_srvs.srv import Trigger
    fut = client.call_async(Trigger.Request())
    while not fut.done() and i < len(stamps):
        rig.pub.publish(encode_wrench(int(stamps[i]), 'ft_sensor', values[i].tolist()))
        ros_session.executor.spin_once(timeout_sec=0.001)
        i += 1
    assert fut.done(), 'no answer while the sensor streamed'
    return fut.result(), i


def test_a_tare_in_contact_is_refused_and_tare_force_overrides(ros_session):
    """3.4 N of simulated contact with the shipped fused model: ~/tare answers why it refuses
    and the estimate keeps the contact force; ~/tare_force takes it (the override)."""
    from std_srvs.srv import Trigger
    t = sim_signals.profile_trial((3.4,), 11, hold_s=6.0, air_s=1.0)
    stamps, wrist = t['stamps'], t['wrist']
    start = int(np.searchsorted(stamps, t['contacts'][0]['start_ns']))
    mid = start + 3000                                  # 3 s into the 6 s contact
    rig = Rig(ros_session, shipped_model_path())
    tare = ros_session.node.create_client(Trigger, 'force_estimator/tare')
    force = ros_session.node.create_client(Trigger, 'force_estimator/tare_force')
    assert tare.wait_for_service(timeout_sec=10) and force.wait_for_service(timeout_sec=10)
    rig.publish(stamps[:mid], wrist[:mid], spin_every=25)
    rig.wait_outputs(mid)
    before = decode_wrench(rig.out.take_raw()[-1])[2][2]
    assert 2.8 < before < 4.0, before                   # the node reads the contact
    i = mid
    while rig.node.pipeline.guard.accepted < mid + 20:
        rig.pub.publish(encode_wrench(int(stamps[i]), 'ft_sensor', wrist[i].tolist()))
        ros_session.executor.spin_once(timeout_sec=0.001)
        i += 1
    bias = rig.node.pipeline.bias_n
    res, i = _call_while_streaming(ros_session, rig, tare, stamps, wrist, i)
    assert not res.success and 'contact' in res.message, res.message
    assert rig.node.pipeline.bias_n == pytest.approx(bias, abs=0.05)   # not taken
    res, i = _call_while_streaming(ros_session, rig, force, stamps, wrist, i)
    assert res.success and 'tared' in res.message, res.message
    assert rig.node.pipeline.bias_n == pytest.approx(before + bias, abs=0.6)


@pytest.mark.parametrize('passthrough', ['lowpass', 'raw'])
def test_saturated_input_never_reaches_the_output(ros_session, tmp_path, passthrough):
    """1e9 N on force.z for 0.5 s: every published force.z stays within saturation_n (the
    last clean fallback is held), the event is logged once, and once the window has passed
    the saturation the output is the one of the same stream without it (no state saw those
    values; the low-pass has forgotten the 0.5 s it did not see to within 1e-6 N)."""
    from grinding_force_estimator.estimator.model_file import save_model
    from grinding_force_estimator.estimator.pipeline import EstimatorPipeline
    from grinding_force_estimator.training.network import build_estimator
    model = save_model(tmp_path / 'ms.npz', build_estimator('cnn_ms', seed=0),
                       training={'plausibility_n': 1e6})
    n = 3000
    stamps, clean = _signal(n, 115.0, fz=3.0)
    values = clean.copy()
    values[1000:1500, 2] = 1e9
    values[1200:1300, 0] = -1e9                                 # and force.x, for a while
    rig = Rig(ros_session, model, saturation_n=1000.0, passthrough=passthrough)
    rig.publish(stamps, values, spin_every=25)
    rig.wait_outputs(n)
    wrenches = np.array([decode_wrench(b)[2] for b in rig.out.take_raw()])
    assert np.abs(wrenches[:, :3]).max() <= 1000.0, np.abs(wrenches).max(axis=0)
    got = wrenches[:, 2]
    assert np.abs(got[1000:1500] - got[999]).max() == 0.0      # the last clean fallback held
    sat = rig.node.pipeline.saturation
    assert (sat.events, sat.samples) == (1, 500)
    assert rig.node._saturation_events == 1                     # logged once
    pipe = EstimatorPipeline(rig.node.estimator, rig.node.pipeline.config)
    expect = np.array([pipe.step(s, 'ft_sensor', v)
                       for s, v in zip(stamps.tolist(), clean.tolist())])
    after = 1500 + rig.node.estimator.feature_config.window
    assert np.abs(got[after:] - expect[after:]).max() < 1e-6
