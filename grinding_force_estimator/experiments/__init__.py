"""The paper's experiments end to end, on simulated data (``gfe reproduce``), one module per
experiment (see ``docs/reproduction.md``):

1. :mod:`.datasets`: simulate Data1..Data4 and the hysteresis test with the simulator's Python
   API into ``OUT/cache/<dataset>/`` (bags whose manifest settings match are reused);
   :mod:`.air`: in-air recordings for the model trained with in-air windows;
2. :mod:`.train_eval`: train every model on the Data1 training split (1000 epochs, Adam 1e-3,
   MSE; one seed), in ``--jobs`` worker processes of one torch thread each, and evaluate every
   model on the test splits of Data1..Data4 (cases a..d) on the same samples;
3. the experiments on those results: :mod:`.cases` (the paper's cases with its models),
   :mod:`.low_band` (low-band deletion, cases a and c), :mod:`.frequency` (raw CNN, STFT,
   MFCC, MS(all), MS(LC)), :mod:`.zero_pad`, :mod:`.tared` (tared-sensor labels), :mod:`.air`
   (the in-air model), :mod:`.paper` (the paper's numbers and claims), :mod:`.friction`,
   :mod:`.hysteresis`, :mod:`.lag` (force steps);
4. :mod:`.tables` and :mod:`.figures`: ``OUT/report.json``, ``OUT/tables.md`` and the PNG
   figures; :mod:`.ship`: with ``ship`` also the shipped models ``models/cnn_ms.npz`` and
   ``models/fused.npz`` with their reports. :mod:`.ideal` is the separate physics-or-pipeline
   check.

:mod:`.runner` runs them in order (:func:`grinding_force_estimator.experiments.runner.run`).
``quick`` runs the same pipeline on fewer, shorter trials and fewer epochs (a smoke test of
the whole chain, minutes instead of tens of minutes); its numbers are not the paper's test.
"""
