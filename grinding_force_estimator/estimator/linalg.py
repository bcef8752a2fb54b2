"""Matrix products that stay on the calling thread (features and the numpy network), and
products whose rows do not depend on how many rows there are (the features).

OpenBLAS spreads larger products over its own threads, which next to our own worker threads
costs more CPU than it saves; the measured limit is in docs/DEVELOPING.md.
"""

import functools

import numpy as np

#: Multiply-adds per matrix product: half of where OpenBLAS starts its threads.
MATMUL_MACS = 1 << 19


def row_step(k, n):
    """Rows per block of a ``(rows, k) @ (k, n)`` product (see :data:`MATMUL_MACS`)."""
    return max(1, MATMUL_MACS // max(1, k * n))


#: Rows per call of :func:`blocks_rowwise`: a multiple of every dgemm kernel's row unroll.
ROW_BLOCK = 16


def padded_rows(rows):
    """``rows`` rounded up to a multiple of :data:`ROW_BLOCK`."""
    return -(-rows // ROW_BLOCK) * ROW_BLOCK


def blocks_rowwise(a, b, out):
    """The calls computing ``a @ b`` into ``out`` ``[shape=(rows, n)]`` in products of exactly
    :data:`ROW_BLOCK` rows, ``a`` and ``out`` having :func:`padded_rows` rows (the padding rows
    are computed and ignored): each row of the result is then the same bit for bit whatever
    the number of rows and wherever the row sits.

    A plain BLAS product is not: OpenBLAS takes other kernels, with another summation order,
    for one row (gemv) and for the last rows of a product, so a frame projected alone (the
    1 kHz stream) and inside a batch (training, replay) would differ in the last bit. Products
    of one fixed shape use one kernel for every row (test/test_linalg.py).
    """
    return [functools.partial(np.matmul, a[r:r + ROW_BLOCK], b, out=out[r:r + ROW_BLOCK])
            for r in range(0, a.shape[0], ROW_BLOCK)]


def matmul_rowwise(a, b, out):
    """Run :func:`blocks_rowwise` now; returns ``out``."""
    for call in blocks_rowwise(a, b, out):
        call()
    return out
