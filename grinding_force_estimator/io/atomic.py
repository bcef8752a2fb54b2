"""Atomic writes: every output file or directory of the package appears complete or not at all.

:func:`replacing` yields a temporary sibling path; when the block succeeds the temporary is
renamed onto the target (a previous file or directory there is replaced), when it fails the
temporary is removed and the target is left as it was.
"""

import contextlib
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import GfeError


def remove(path):
    """Remove a file, a link or a directory tree at ``path`` (nothing if absent)."""
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


def install(tmp, path):
    """Move a finished ``tmp`` (file or directory) onto ``path``, replacing what is there."""
    tmp, path = Path(tmp), Path(path)
    old = None
    if path.exists() or path.is_symlink():
        old = path.with_name(f'.{path.name}.old-{os.getpid()}-{os.urandom(4).hex()}')
        os.replace(path, old)
    os.replace(tmp, path)
    if old is not None:
        remove(old)


@contextlib.contextmanager
def replacing(path, suffix=''):
    """``with replacing(path) as tmp:`` write ``tmp`` (a file or a directory you create);
    on success it is installed at ``path``. ``suffix`` is appended to the temporary name
    (e.g. ``'.mcap'`` for writers that look at the extension)."""
    path = Path(path)
    tmp = path.with_name(f'.{path.name}.tmp-{os.getpid()}-{os.urandom(4).hex()}{suffix}')
    try:
        yield tmp
        install(tmp, path)
    finally:
        remove(tmp)


def write_text(path, text):
    """Write ``text`` to ``path`` atomically (parents created); returns the Path."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with replacing(path) as tmp:
            tmp.write_text(text)
    except OSError as exc:
        raise GfeError(f'cannot write {str(path)!r}: {exc}') from None
    return path


def jsonable(x):
    """``x`` with numpy scalars/arrays as Python values and non-finite floats as None."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_json(path, data, indent=1, sort_keys=False):
    """Write ``data`` as JSON (see :func:`jsonable`) to ``path`` atomically."""
    return write_text(path, json.dumps(jsonable(data), indent=indent, sort_keys=sort_keys)
                      + '\n')


def save_figure(fig, path, **savefig):
    """Save a matplotlib figure as ``path`` (PNG) atomically and close it; returns the name."""
    import matplotlib.pyplot as plt
    path = Path(path)
    try:
        with replacing(path, suffix=path.suffix) as tmp:
            fig.savefig(tmp, **savefig)
    finally:
        plt.close(fig)
    return path.name


def save_npz(path, compressed=False, **arrays):
    """``numpy.savez`` (or ``savez_compressed``) to ``path`` atomically; returns the Path."""
    path = Path(path)
    with replacing(path, suffix='.npz') as tmp:
        (np.savez_compressed if compressed else np.savez)(tmp, **arrays)
    return path
