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
    rows = a.shape[0]
    if rows % ROW_BLOCK or out.shape[0] != rows:
        raise ValueError(f'blocks_rowwise: {rows} rows (out {out.shape[0]}) is not a multiple '
                         f'of {ROW_BLOCK}')
    return [functools.partial(np.matmul, a[r:r + ROW_BLOCK], b, out=out[r:r + ROW_BLOCK])
            for r in range(0, rows, ROW_BLOCK)]
