"""Datasets, training windows, augmentation, training facts and the torch training loop.

Only ``network``, ``trainer`` and ``augment`` import torch; the rest is numpy.
"""
