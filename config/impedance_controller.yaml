# impedance_controller node parameters: the paper's gains (x, y, z slides). See docs/ros.md.
impedance_controller:
  ros__parameters:
    # 'estimate' = ft_sensor/wrench_filtered (the force_estimator's output);
    # 'raw' = ft_sensor/wrench low-passed at raw_lowpass_hz (conventional control).
    force_source: 'estimate'
    raw_lowpass_hz: 5.0
    # Impedance law f = Kp (p_cmd - p) - Kd v + Kf (F - F_cmd), DOB-compensated.
    kp: [700.0, 700.0, 150.0]       # stiffness [N/m]
    kd: [70.0, 70.0, 120.0]         # damping [N s/m]
    kf: [0.0, 0.0, 0.1]             # force feedback [N/N] (z only); 1.5 N per mm on z
    inertia: [1.58, 1.40, 0.80]     # target = nominal mass [kg]
    derivative_cutoff_hz: 10.0      # velocity filter [Hz]
    dob_cutoff_hz: 30.0             # disturbance observer bandwidth [Hz]
    period: 0.001                   # control period = robot state period [s]
    actuator_limit_n: 200.0         # clamp on |actuator force| per axis [N]
    # Largest pressing force [N]: commands are clamped to it; a measured force above it
    # retracts until it falls below 80 % of it.
    force_limit_n: 30.0
    # Force information older than this [s] -> stop pushing and retract retract_distance [m].
    watchdog_timeout: 0.015
    # How the force's age is measured: stamps = robot state stamp - force stamp (both on one
    # clock; a stall of the whole host is not a fault), wall = time since it arrived.
    watchdog_clock: stamps
    retract_distance: 0.005
    feed_rate: 0.005                # speed along ~/path [m/s]
    force_command: 0.0              # initial force command [N]
    diagnostics_period: 1.0         # [s]
    # SCHED_FIFO priority of the node's 1 kHz thread(s), 0-99 (0: normal scheduling, the
    # default). Like ros2_control's thread_priority (50); needs an rtprio limit or
    # CAP_SYS_NICE, else the node warns and runs normally. Read-only.
    thread_priority: 0
