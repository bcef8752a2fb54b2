"""Matrix products in row blocks equal one product."""

import numpy as np

from grinding_force_estimator import linalg


def test_matmul_blocks_equal_one_product(monkeypatch):
    rng = np.random.default_rng(3)
    a = rng.normal(size=(1000, 88))
    b = rng.normal(size=(88, 45))
    monkeypatch.setattr(linalg, 'MATMUL_MACS', 88 * 45 * 7)      # blocks of 7 rows
    assert linalg.row_step(88, 45) == 7
    out = linalg.matmul_rows(a, b, np.empty((1000, 45)))
    np.testing.assert_allclose(out, a @ b, rtol=1e-13, atol=1e-12)
