"""Transitional alias of :mod:`grinding_force_estimator.io.cdr` (removed once every caller
imports the new path)."""
import sys

from grinding_force_estimator.io import cdr as _module

sys.modules[__name__] = _module
