"""Matrix products that stay on the calling thread (features and the numpy network), and
products whose rows do not depend on how many rows there are (the features).

OpenBLAS spreads larger products over its own threads (measured with OpenBLAS 0.3.31: 0.86 M
multiply-adds stay on the calling thread, 1.0 M do not), which on a shared 2-core machine, and
next to our own worker threads, costs several times the CPU it saves.
"""

import functools

import numpy as np

#: Multiply-adds per matrix product: half the measured limit above, leaving a margin.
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

    A plain BLAS product is not: OpenBLAS (0.3.31) takes other kernels, with another
    summation order, for one row (gemv), for the last rows of a product and above the size
    where it splits over threads, so a frame projected alone (the 1 kHz stream) and the same
    frame inside a batch (training, replay) differed in the last bit. Products of one fixed
    shape use one kernel for every row (measured: equal for any row count, offset and
    alignment). Cost: about half a full BLAS product on this machine (the blocks stay on the
    calling thread), and 16 rows where the stream needs 1-9.
    """
    return [functools.partial(np.matmul, a[r:r + ROW_BLOCK], b, out=out[r:r + ROW_BLOCK])
            for r in range(0, a.shape[0], ROW_BLOCK)]


def matmul_rowwise(a, b, out):
    """Run :func:`blocks_rowwise` now; returns ``out``."""
    for call in blocks_rowwise(a, b, out):
        call()
    return out
