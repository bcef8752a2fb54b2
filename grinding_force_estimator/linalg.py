"""Matrix products that stay on the calling thread (features and the numpy network), and one
whose rows do not depend on how many rows it is given (the features).

OpenBLAS spreads larger products over its own threads (measured with OpenBLAS 0.3.31: 0.86 M
multiply-adds stay on the calling thread, 1.0 M do not), which on a shared 2-core machine, and
next to our own worker threads, costs several times the CPU it saves.
"""

import numpy as np

#: Multiply-adds per matrix product: half the measured limit above, leaving a margin.
MATMUL_MACS = 1 << 19


def row_step(k, n):
    """Rows per block of a ``(rows, k) @ (k, n)`` product (see :data:`MATMUL_MACS`)."""
    return max(1, MATMUL_MACS // max(1, k * n))


def matmul_rows(a, b, out):
    """``a @ b`` into ``out`` for 2-D ``a`` ``[shape=(rows, k)]``, in row blocks small enough
    that the BLAS stays on the calling thread."""
    rows = a.shape[0]
    step = row_step(a.shape[1], b.shape[1])
    if rows <= step:
        return np.matmul(a, b, out=out)
    for r in range(0, rows, step):
        np.matmul(a[r:r + step], b, out=out[r:r + step])
    return out


def matmul_rowwise(a, b, out):
    """``a @ b`` into ``out`` for 2-D ``a`` ``[shape=(rows, k)]``, each row of the result the
    same bit for bit whatever the number of rows and wherever the row sits in ``a``.

    A BLAS product is not: OpenBLAS (0.3.31) takes other kernels, with another summation order,
    for one row (gemv), for a few rows and for the edge rows of a block, so a frame projected
    alone (the 1 kHz stream) and the same frame inside a batch (training, replay) differed in
    the last bit. ``np.einsum`` without ``optimize`` sums over ``k`` in one fixed order per
    element, on the calling thread (measured: 5 us for one 100 x 46 row, 2 ms for 1,000 rows,
    4-6x a BLAS product).
    """
    return np.einsum('rk,kn->rn', a, b, out=out)
