"""Error metrics [N]: running sums of ``estimate - reference`` and the pooled numbers."""

import math

import numpy as np


def metrics(estimate, reference):
    """``{'rmse', 'mae', 'max_error', 'bias', 'n'}`` of ``estimate - reference`` [N]."""
    acc = Errors()
    acc.add(np.asarray(estimate, np.float64) - np.asarray(reference, np.float64))
    return acc.metrics()


class Errors:
    """Running sums of errors [N] (pooled metrics without keeping the errors)."""

    def __init__(self):
        self.n, self.sq, self.ab, self.sum, self.max = 0, 0.0, 0.0, 0.0, 0.0

    def add(self, e):
        if e.size:
            self.n += int(e.size)
            self.sq += float(np.sum(e * e))
            self.ab += float(np.sum(np.abs(e)))
            self.sum += float(np.sum(e))
            self.max = max(self.max, float(np.max(np.abs(e))))

    def merge(self, other):
        self.n += other.n
        self.sq += other.sq
        self.ab += other.ab
        self.sum += other.sum
        self.max = max(self.max, other.max)

    def metrics(self):
        if self.n == 0:
            return {'rmse': None, 'mae': None, 'max_error': None, 'bias': None, 'n': 0}
        return {'rmse': math.sqrt(self.sq / self.n), 'mae': self.ab / self.n,
                'max_error': self.max, 'bias': self.sum / self.n, 'n': self.n}
