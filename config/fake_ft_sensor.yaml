# fake_ft_sensor node parameters: the simulated grinder + F/T sensor (docs/ros.md). The key '/**'
# applies them to the node under any name and in any namespace (ros2 run ... --ros-args -r
# __ns:=/cell1 -r __node:=other_name --params-file this.yaml). Generated from
# nodes.settings.FakeSensorSettings; a default is changed there, then regenerated:
# python -m grinding_force_estimator.nodes.settings --write config
/**:
  ros__parameters:
    # Seed of the simulator and the sensor model (range [0, 2147483647]; read-only)
    seed: 0
    # Randomise the grinder (friction, motor, unbalance) and the sensor draws from the seed
    # (read-only)
    randomise: false
    # Apply the F/T error model (hysteresis, creep, drift, noise, ...) to the wrist (read-only)
    sensor_errors: true
    # Offset added to the wrist force.z from offset_at_s on [N] (range [-1000.0, 1000.0];
    # changeable at run time)
    offset_n: 0.0
    # Simulated time the offset appears [s] (range [0.0, 1000000.0]; changeable at run time)
    offset_at_s: 0.0
    # Linear drift of the wrist force.z [N/s] (range [-100.0, 100.0]; read-only)
    drift_rate_n_per_s: 0.0
    # Weight present at tare (reads low by it afterwards) [N] (range [-1000.0, 1000.0]; read-only)
    tare_weight_n: 0.0
    # Automatic tare in air at this simulated time [s] (< 0.016: none) (range [0.0, 1000000.0];
    # read-only)
    tare_at_s: 0.2
    # Lockstep: the longest wait for the command of a state [s] (range [0.001, 10.0]; changeable at
    # run time)
    command_timeout: 0.05
    # A force command stamped more than this before the current state (simulated time) is not
    # applied: the drive holds its position itself until one arrives in time [s] (range [0.0,
    # 10.0]; read-only)
    max_command_delay: 0.003
    # Behind by more than this, stop catching up (skip wall time) [s] (range [0.002, 10.0];
    # read-only)
    max_catch_up: 0.05
    # Hold the carrier against gravity (brakes) until the first force command arrives; false =
    # drives off, it drops onto the table (read-only)
    hold_until_command: true
    # After publishing a state, wait (at most command_timeout) for the force command stamped with
    # it before the next step: the loop delay is one step whatever the host load; slower than real
    # time when the loop is slow (read-only)
    lockstep: false
    # Publish ~/spindle_hz (read-only)
    publish_spindle: true
    # Queue depth of the published topics [messages] (range [1, 100000]; read-only)
    publish_depth: 100
    # Period of /diagnostics [s] (range [0.05, 60.0]; read-only)
    diagnostics_period: 1.0
    # SCHED_FIFO priority of the 1 kHz simulation thread and of the executor thread (they share the
    # GIL), 0-99 (0: normal scheduling). Like ros2_control's thread_priority (50); needs an rtprio
    # limit or CAP_SYS_NICE, else the node warns and runs normally (range [0, 99]; read-only)
    thread_priority: 0
