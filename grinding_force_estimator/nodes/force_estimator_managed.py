"""force_estimator as a managed (lifecycle) node: the same node, started by transitions.

``ros2 run grinding_force_estimator force_estimator_managed --ros-args --params-file
config/force_estimator.yaml``, then ``ros2 lifecycle set /force_estimator configure`` and
``activate`` (or a lifecycle manager, e.g. nav2_lifecycle_manager). The plain
``force_estimator`` executable, which estimates from the start, stays the default.

* unconfigured (after start-up): parameters declared, nothing loaded, no topic.
* ``configure``: loads the model (a missing or bad file: the transition fails with the reason
  in the log, the node stays unconfigured), builds the pipeline from the current parameters,
  creates the outputs (lifecycle publishers), ``~/tare``, ``/diagnostics`` and the timers.
* ``activate``: subscribes the input and publishes; the window warms up again from the first
  sample.
* ``deactivate``: unsubscribes; nothing is published (``/diagnostics`` goes on, saying
  ``inactive``).
* ``cleanup``: frees the model, the pipeline and every topic, service and timer;
  ``shutdown`` from any state does the same.
* a transition not available from the current state (``activate`` while unconfigured, e.g.
  after a failed ``configure``): refused (``success: false``) with a warning naming the state
  and the transitions it has; the node stays as it was. (rclpy's own LifecycleNode lets the
  state machine's ``RCLError`` end the process.)

The input is served by its own thread (:class:`~grinding_force_estimator.nodes.input_loop.
InputLoop`); ``deactivate`` stops it and returns only after the sample under way, so nothing
is handled or published after it (a callback of the executor could otherwise run for a message
taken before the subscription was destroyed).

Topics, parameters and diagnostics are the plain node's
(:mod:`grinding_force_estimator.nodes.force_estimator`).
"""

import sys

from grinding_force_estimator.errors import GfeError, ModelFileError
from grinding_force_estimator.nodes._common import run_node
from grinding_force_estimator.nodes.force_estimator import NODE_NAME, EstimatorParts


def _lifecycle_base():
    from rclpy.lifecycle import LifecycleNode
    return LifecycleNode


class ManagedForceEstimatorNode(EstimatorParts, _lifecycle_base()):
    """The force_estimator node as a ``rclpy.lifecycle.LifecycleNode`` (module docstring)."""

    def __init__(self, node_name=NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self._declare()
        self._active = False
        srv = getattr(self, '_service_change_state', None)
        if srv is not None:
            srv.callback = self._checked_change_state(srv.callback)

    def _checked_change_state(self, change_state):
        """``change_state`` (rclpy's ChangeState service callback) refusing a transition that
        the current state does not have, instead of raising ``RCLError`` in the executor."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        def callback(request, response):
            machine = self._state_machine
            state = machine.current_state[1]
            available = {t[0]: t[1] for t in machine.available_transitions}
            t = request.transition
            if (t.label and t.label not in available.values()) or \
                    (not t.label and t.id not in available):
                what = repr(t.label) if t.label else f'id {t.id}'
                self.get_logger().warn(
                    f'transition {what} refused: not available in state {state!r} '
                    f'(available: {", ".join(sorted(available.values()))})')
                response.success = False
                return response
            try:
                return change_state(request, response)
            except _rclpy.RCLError as exc:
                self.get_logger().error(f'transition {t.label or t.id} failed in state '
                                        f'{state!r}: {exc}')
                response.success = False
                return response
        return callback

    def on_configure(self, state):
        from rclpy.lifecycle import TransitionCallbackReturn
        try:
            self._configure(lifecycle=True)
        except (GfeError, ModelFileError) as exc:
            self.get_logger().error(f'configure failed: {type(exc).__name__}: {exc}')
            if self._entities:
                self._release()
            self.pipeline = self.estimator = None
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(
            f'{self.fqn}: configured, model {self.estimator.name!r} ({self.estimator.kind}) '
            f'from {self.model_path}')
        return super().on_configure(state)

    def on_activate(self, state):
        self.pipeline.reset()
        self._subscribe()
        self._active = True
        result = super().on_activate(state)      # enables the lifecycle publishers
        self._log_started()
        return result

    def on_deactivate(self, state):
        self._unsubscribe()
        self._active = False
        self.get_logger().info(f'{self.fqn}: deactivated, publishing nothing')
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        self._release()
        self.get_logger().info(f'{self.fqn}: cleaned up, model and topics freed')
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        if self._entities:
            self._release()
        self._active = False
        return super().on_shutdown(state)

    def diagnostics_values(self):
        level, message, values = super().diagnostics_values()
        values['lifecycle'] = 'active' if self._active else 'inactive'
        if not self._active:
            level, message = 'OK', 'inactive (lifecycle): not subscribed, publishing nothing'
        return level, message, values


def main(args=None):
    """Console script ``force_estimator_managed``; returns the exit code."""
    return run_node(ManagedForceEstimatorNode, args=args, name=NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
