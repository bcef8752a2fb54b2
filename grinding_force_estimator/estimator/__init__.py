"""What the node and replay run, numpy only: features, forward pass, model file, fusion,
self-diagnosis, the per-sample pipeline and its executor over arrays.

Imports nothing from training, evaluation, sim, experiments, demo, bench, nodes or commands
(test/test_layers.py).
"""
