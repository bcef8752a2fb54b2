"""force_estimator over DDS: what the fused estimator learned and when, on ``~/calibration``
and in ``/diagnostics`` (the learned bias, the drift rate, the MS law's scale, the air zeros
and the stamp of the last one), equal to the offline pipeline's."""

import numpy as np
import pytest

import sim_signals
from grinding_force_estimator.estimator.model_file import shipped_model_path
from grinding_force_estimator.estimator.pipeline import EstimatorPipeline

from conftest_ros import Collector
from test_node_estimator_policy import Rig

pytestmark = pytest.mark.ros


def test_the_node_says_what_it_learned_and_when(ros_session):
    from diagnostic_msgs.msg import DiagnosticArray
    t = sim_signals.profile_trial((2.0, 2.5), 11, hold_s=2.0, air_s=2.0)
    stamps, wrist = t['stamps'], t['wrist']
    second = t['contacts'][1]['start_ns']
    n = int(np.searchsorted(stamps, second + 1_500_000_000))   # 1.5 s into the 2nd contact
    rig = Rig(ros_session, shipped_model_path())
    cal = Collector(ros_session, DiagnosticArray, 'force_estimator/calibration')
    for c in range(0, n, 2000):         # chunks within the 5000-deep input queue
        e = min(n, c + 2000)
        rig.publish(stamps[c:e], wrist[c:e], spin_every=25)
        rig.wait_outputs(e)
    pipe = EstimatorPipeline(rig.node.estimator, rig.node.pipeline.config)
    for s, v in zip(stamps[:n].tolist(), wrist[:n].tolist()):
        pipe.step(s, 'ft_sensor', v)
    want = pipe.calibration()
    assert want['zeros'] >= 1
    # the zero was measured in the air between the two contacts
    assert t['contacts'][0]['end_ns'] < want['last_zero_stamp_ns'] < second

    def latest():
        msgs = [m for m in cal.messages if m.status]
        if not msgs:
            return None
        st = msgs[-1].status[0]
        return st, {kv.key: kv.value for kv in st.values}

    assert ros_session.spin_until(lambda: latest() is not None and latest()[1]['air zeros']
                              == str(want['zeros']), timeout=10)
    st, kv = latest()
    assert st.name == '/force_estimator: calibration' and st.hardware_id == 'ft_sensor'
    assert st.message == want['state'] == kv['calibration state']
    assert kv['last zero stamp [ns]'] == str(want['last_zero_stamp_ns'])
    assert float(kv['learned bias [N]']) == pytest.approx(want['bias_n'], abs=1e-5)
    assert float(kv['law scale']) == pytest.approx(want['scale'], rel=1e-5)
    assert float(kv['drift rate [N/s]']) == pytest.approx(want['rate_n_per_s'], abs=1e-6)
    assert float(kv['drift rate uncertainty [N/s]']) == pytest.approx(
        want['rate_sigma_n_per_s'], rel=1e-5)
    assert ros_session.spin_until(lambda: any(kv.get('air zeros') == str(want['zeros'])
                                          for kv, _ in rig.statuses()), timeout=10)
