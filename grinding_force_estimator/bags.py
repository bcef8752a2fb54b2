"""Transitional alias of :mod:`grinding_force_estimator.io.bags` (removed once every caller
imports the new path)."""
import sys

from grinding_force_estimator.io import bags as _module

sys.modules[__name__] = _module
