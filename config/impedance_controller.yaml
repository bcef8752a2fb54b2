# impedance_controller node parameters: the paper's gains (x, y, z slides) (docs/ros.md). The key
# '/**' applies them to the node under any name and in any namespace (ros2 run ... --ros-args -r
# __ns:=/cell1 -r __node:=other_name --params-file this.yaml). Generated from
# control.config.ControllerConfig and nodes.settings.ControllerNodeSettings; a default is changed
# there, then regenerated:
# python -m grinding_force_estimator.nodes.settings --write config
/**:
  ros__parameters:
    # estimate = ft_sensor/wrench_filtered (the estimator), raw = ft_sensor/wrench low-passed in
    # the node (one of estimate, raw; read-only)
    force_source: 'estimate'
    # Low-pass of the raw force (force_source raw) [Hz] (range [0.1, 400.0]; read-only)
    raw_lowpass_hz: 5.0
    # Impedance gain kp for x, y, z [N/m] (3 values; read-only)
    kp: [700.0, 700.0, 150.0]
    # Impedance gain kd for x, y, z [N s/m] (3 values; read-only)
    kd: [70.0, 70.0, 120.0]
    # Impedance gain kf for x, y, z [N/N] (3 values; read-only)
    kf: [0.0, 0.0, 0.1]
    # Impedance gain inertia for x, y, z [kg] (3 values; read-only)
    inertia: [1.58, 1.4, 0.8]
    # Velocity filter [Hz] (range [0.1, 400.0]; read-only)
    derivative_cutoff_hz: 10.0
    # Disturbance observer bandwidth [Hz] (range [0.1, 400.0]; read-only)
    dob_cutoff_hz: 30.0
    # Control period = robot state period [s] (range [0.0001, 0.1]; read-only)
    period: 0.001
    # Clamp on |actuator force| per axis [N] (range [0.1, 5000.0]; read-only)
    actuator_limit_n: 200.0
    # Largest pressing force: commands are clamped to it, a measured force above it retracts [N]
    # (range [0.1, 1000.0]; read-only)
    force_limit_n: 30.0
    # Force information older than this -> retract [s] (range [0.001, 10.0]; read-only)
    watchdog_timeout: 0.015
    # Age of the force: stamps = robot state stamp - force stamp (one clock), wall = time since it
    # arrived (one of stamps, wall; read-only)
    watchdog_clock: 'stamps'
    # A control step whose force is older than this (watchdog_clock) is held: the carrier kept
    # where it is, the path paused, no force feedback; a robot state more than this after the
    # previous one (stamps) is late too [s] (range [0.001, 10.0]; read-only)
    max_input_age: 0.01
    # Window of the late-step check [s] (range [0.01, 60.0]; read-only)
    late_window: 1.0
    # More late (held or missed) control periods than this fraction of late_window -> retract
    # (range [0.0, 1.0]; read-only)
    max_late_fraction: 0.25
    # Largest speed of the position command: targets, paths and retracts are followed at most this
    # fast [m/s] (range [1e-06, 10.0]; read-only)
    max_speed: 0.05
    # A carrier speed (any axis) above this in force control for velocity_limit_time -> retract
    # [m/s] (range [0.0001, 100.0]; read-only)
    velocity_limit: 0.1
    # How long the speed must stay above velocity_limit: a touch-down or a burst of late states
    # moves the filtered velocity for a few ms, a runaway for longer [s] (range [0.0, 1.0];
    # read-only)
    velocity_limit_time: 0.02
    # A carrier farther than this (any axis) from its position command in force control -> retract
    # [m] (range [0.0001, 10.0]; read-only)
    max_position_error: 0.02
    # In force control with a force command > 0, the path waits while the carrier is more than this
    # above its position command (z) and presses with less than half the command: a tool slowed on
    # its way down (held steps on a busy PC) touches down where its stroke starts, not along it; 0
    # = the path never waits [m] (range [0.0, 0.5]; read-only)
    approach_gap: 0.0005
    # Position commands are clipped to workspace_low..workspace_high, x, y, z [m] (3 values;
    # read-only)
    workspace_low: [-0.5, -0.5, -0.05]
    # Upper corner of the workspace, x, y, z [m] (3 values; read-only)
    workspace_high: [0.5, 0.5, 0.5]
    # Bandwidth of the delay-tolerant position law of waiting, retract and hold (PID on the nominal
    # inertia with its weight fed forward, no disturbance observer) [rad/s] (range [0.5, 100.0];
    # read-only)
    hold_bandwidth: 6.0
    # Retract target above the z at the trip [m] (range [0.0, 0.5]; read-only)
    retract_distance: 0.005
    # Speed along ~/path [m/s] (range [1e-06, 1.0]; changeable at run time)
    feed_rate: 0.005
    # Initial force command [N] (range [0.0, 1000.0]; read-only)
    force_command: 0.0
    # Period of /diagnostics [s] (range [0.05, 60.0]; read-only)
    diagnostics_period: 1.0
    # SCHED_FIFO priority of the node's executor thread, 0-99 (0: normal scheduling). Like
    # ros2_control's thread_priority (50); needs an rtprio limit or CAP_SYS_NICE, else the node
    # warns and runs normally (range [0, 99]; read-only)
    thread_priority: 0
