"""What the demo's tests share: the short scenario (one short stroke) and the shipped model,
which every demo test needs (the demo refuses other models; a missing one is a failure)."""

import numpy as np

from grinding_force_estimator.demo import letter
from grinding_force_estimator.demo.analysis import contact_mask
from grinding_force_estimator.demo.config import RunData

from conftest_ros import REPO

SHIPPED = REPO / 'models' / 'cnn_ms.npz'
#: One short stroke of a small "A": about 2.7 s of simulated time per run.
SHORT = dict(height_m=0.008, width_m=0.006, strokes=1, lift_m=0.002, settle_s=0.3,
             tail_s=0.2)


def shipped_model():
    """The committed models/cnn_ms.npz (asserted present: the demo runs nothing else)."""
    assert SHIPPED.is_file(), f'{SHIPPED} is missing: the demo needs the shipped model'
    return SHIPPED


MS = 1_000_000


def recording(cfg, ref_in_contact, feedback_bias, start_ns=5 * MS):
    """The scenario's path sampled at 1 kHz, the reference ``ref_in_contact`` inside the
    contact phase and 0 N outside, the feedback ``feedback_bias`` above the reference."""
    path = cfg.path()
    pos = letter.sample_path(path.points[0], path.points[1:], cfg.feed_m_per_s)
    n = pos.shape[0]
    stamps = start_ns + np.arange(n, dtype=np.int64) * MS
    data = RunData(stamps_ns=stamps, wrist=np.zeros((n, 6)), reference=np.zeros((n, 6)),
                   estimate=np.full(n, np.nan), feedback=np.zeros(n), position=pos,
                   spindle_hz=np.full(n, 250.0), path_start_ns=int(stamps[0]),
                   stats={'mode': 'test', 'real_time_factor': float('nan')})
    mask = contact_mask(data, cfg)
    data.reference[mask, 2] = ref_in_contact
    data.feedback[:] = data.reference[:, 2] + feedback_bias
    return data, mask
