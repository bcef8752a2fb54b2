"""Progress on stderr: a line per step of a long job, and a bar with an ETA for long streams."""

import sys
import time


def to_stderr(msg):
    """Print one progress line on stderr (flushed)."""
    print(msg, file=sys.stderr, flush=True)


def every(progress, k):
    """``progress`` for every ``k``-th message only (a trainer reports 20 per model)."""
    count = [0]

    def out(msg):
        if count[0] % k == k - 1:
            progress(msg)
        count[0] += 1
    return out


class Bar:
    """A progress bar with an ETA on ``stream`` (stderr), throttled to ``every`` seconds:
    ``update(done)`` with ``done`` out of ``total`` units of ``unit_s`` seconds of signal."""

    def __init__(self, label, total, unit_s, stream=None, every=1.0):
        self.label, self.total, self.unit_s = label, max(int(total), 1), unit_s
        self.stream, self.every = stream or sys.stderr, every
        self.t0 = time.perf_counter()
        self._last = -1e9
        self._tty = hasattr(self.stream, 'isatty') and self.stream.isatty()
        self._shown = False

    def update(self, done, final=False):
        now = time.perf_counter()
        if not final and now - self._last < (self.every if self._tty else 10 * self.every):
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        el = now - self.t0
        speed = done * self.unit_s / el if el > 0 else 0.0
        eta = el * (1 - frac) / frac if frac > 0 else float('nan')
        bar = '#' * int(30 * frac) + '-' * (30 - int(30 * frac))
        text = (f'[{self.label}] [{bar}] {100 * frac:5.1f}%  {done * self.unit_s / 60:.1f}/'
                f'{self.total * self.unit_s / 60:.1f} min of signal, {speed:.0f}x real time, '
                f'{el:.0f} s, ETA {eta:.0f} s')
        self.stream.write(('\r' + text) if self._tty else text + '\n')
        if final and self._tty:
            self.stream.write('\n')
        self.stream.flush()
        self._shown = True
