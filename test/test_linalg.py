"""Matrix products: row blocks that keep OpenBLAS on the calling thread, and row blocks whose
rows are the same bit for bit however many rows there are (the features' projection)."""

import numpy as np

from grinding_force_estimator.estimator import linalg


def test_row_step_keeps_each_product_under_the_limit(monkeypatch):
    monkeypatch.setattr(linalg, 'MATMUL_MACS', 88 * 45 * 7)
    assert linalg.row_step(88, 45) == 7
    assert linalg.row_step(10 ** 6, 45) == 1                       # never zero rows


def test_rowwise_rows_do_not_depend_on_the_rows_around_them():
    rng = np.random.default_rng(3)
    a = rng.random((3000, 130))
    b = rng.random((130, 46))
    rp = linalg.padded_rows(3000)
    assert rp % linalg.ROW_BLOCK == 0 and rp - 3000 < linalg.ROW_BLOCK
    pad = np.zeros((rp, 130))
    pad[:3000] = a
    whole = linalg.matmul_rowwise(pad, b, np.empty((rp, 46)))[:3000]
    np.testing.assert_allclose(whole, a @ b, rtol=1e-13)
    for start, rows in ((0, 1), (5, 1), (7, 3), (100, 17), (1001, 64)):
        n = linalg.padded_rows(rows)
        part = np.ones((n, 130))          # whatever the padding rows hold
        part[:rows] = a[start:start + rows]
        got = linalg.matmul_rowwise(part, b, np.empty((n, 46)))[:rows]
        assert got.tobytes() == whole[start:start + rows].tobytes(), (start, rows)
