"""The closed-loop demo: grind the letter "A" in simulation at 1 kHz (``gfe demo``), its pure
parts (no rclpy; the run over DDS is :mod:`grinding_force_estimator.nodes.demo_run`).

Four runs (see docs/demo.md): force feedback from the conventional signal (wrist force
low-passed at 5 Hz in the controller, ``force_source:=raw``) and from the estimator
(``force_source:=estimate``), each without and with a wrist offset error present from the
start (the fake sensor's ``offset_n``). Per run: the contact force (reference sensor under the
workpiece) against the command over the contact phase (where the carrier is over a stroke
and on the surface, from ``settle_s`` after its touch-down to 0.2 s of feed before the stroke's
end: :func:`.analysis.contact_phase`), the feedback signal against the reference, the ground
depth by Preston's law (:mod:`grinding_force_estimator.demo.preston`), the real-time factor
and the late steps.

The estimator in the loop is by default the *fused* estimator built from the shipped CNN+MS
network (5 Hz low-pass of the wrist force minus a bias learned from the drift-free MS estimate,
:mod:`estimator.fusion`); ``estimator='ms'`` feeds the CNN+MS estimate itself
back. The MS estimate lags the force by the spindle's mechanical time constant (0.18 s, physics)
plus the 512 ms window: with the paper's gains that loop oscillates (measured; docs/demo.md).

Modules: :mod:`.config` (the scenario, the run specs, the loop's settings), :mod:`.letter`
(strokes and tool path), :mod:`.preston` (depth map), :mod:`.model` (the estimator the loop
loads), :mod:`.analysis` (metrics, targets, table), :mod:`.offline` (the scenario in this
process without ROS, for tests and for cross-checking the ROS loop), :mod:`.report` and
:mod:`.figures` (the files), :mod:`.session` (the whole demo through a runner). Progress goes
to stderr.
"""

from grinding_force_estimator.demo.config import THREAD_PRIORITY, DemoConfig, RunData, runs_for

__all__ = ['THREAD_PRIORITY', 'DemoConfig', 'RunData', 'runs_for']
