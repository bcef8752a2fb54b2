# fake_ft_sensor node parameters: the simulated grinder + F/T sensor. See docs/ros.md.
fake_ft_sensor:
  ros__parameters:
    seed: 0                         # simulator and sensor-model seed
    randomise: false                # randomise grinder and sensor draws from the seed
    sensor_errors: true             # F/T error model: hysteresis, creep, drift, noise, ...
    offset_n: 0.0                   # offset added to the wrist force.z [N] ...
    offset_at_s: 0.0                # ... from this simulated time on [s]
    drift_rate_n_per_s: 0.0         # linear drift of the wrist force.z [N/s]
    tare_weight_n: 0.0              # weight present at tare time [N] (reads low afterwards)
    tare_at_s: 0.2                  # automatic tare in air at this simulated time [s]
    command_timeout: 0.05           # older force command -> zero actuator force [s]
    max_catch_up: 0.05              # further behind real time -> skip, stop catching up [s]
    hold_until_command: true        # brakes hold the carrier until the first force command
    # wait (<= command_timeout) for the command of each state before the next step: loop
    # delay of one step whatever the load (slower than real time on a loaded host)
    lockstep: false
    publish_spindle: true           # publish ~/spindle_hz
    publish_depth: 100              # queue depth of the published topics
    diagnostics_period: 1.0         # [s]
    # SCHED_FIFO priority of the node's 1 kHz thread(s), 0-99 (0: normal scheduling, the
    # default). Like ros2_control's thread_priority (50); needs an rtprio limit or
    # CAP_SYS_NICE, else the node warns and runs normally. Read-only.
    thread_priority: 0
