# force_estimator node parameters (ros2 run grinding_force_estimator force_estimator
#   --ros-args --params-file config/force_estimator.yaml). See docs/ros.md.
force_estimator:
  ros__parameters:
    # Model file written by `gfe train`; '' = the shipped CNN+MS model
    # (share/grinding_force_estimator/models/cnn_ms.pt). Read-only.
    model_path: ''
    # Expected input rate [Hz]; must equal the model's sample rate. Read-only.
    sample_rate_hz: 1000.0
    # Output until the 512-sample buffer is full (after start and after every reset):
    # 'lowpass' = the 5 Hz low-passed wrist force.z, 'none' = publish nothing.
    warmup: 'lowpass'
    # Publish every k-th output (1 = one estimate per input sample). Changeable at run time.
    decimation: 1
    # The five other axes: 'raw' = copied from the input, 'lowpass' = low-passed.
    passthrough: 'raw'
    # Cut-off of the warm-up / pass-through low-pass [Hz]. Read-only.
    lowpass_cutoff_hz: 5.0
    # A stamp gap (or a jump back) longer than this resets the buffer and warms up again [s].
    max_gap: 0.05
    # No input for this long on the wall clock (the stream stopped, or this node stalled) also
    # resets and warms up again, even when the stamps continue (a paused simulator) [s].
    max_silence: 0.25
    # Period of the /diagnostics status [s].
    diagnostics_period: 1.0
    # Input QoS: 'best_effort' (SensorDataQoS, REP 2003: accepts reliable and best-effort
    # publishers) or 'reliable' (lossless bag replay). Read-only.
    input_reliability: 'best_effort'
    # Output when the self-diagnosis finds the estimate invalid (~/valid false; reason on
    # /diagnostics: spindle_out_of_range, no_contact, lateral_motion, saturated,
    # rate_mismatch): 'fallback' = the 5 Hz low-passed force.z minus the learned bias (fused
    # models) or minus the ~/tare offset (others); 'estimate' = the model's estimate anyway
    # (except at a wrong input rate: the fallback); 'none' = publish nothing.
    invalid_output: 'fallback'
    # |force x, y or z| above this [N] = a saturated sensor: invalid (fallback) + WARN.
    saturation_n: 1000.0
    # Input / output queue depths [messages]. Read-only.
    input_depth: 50
    output_depth: 100
    # SCHED_FIFO priority of the node's 1 kHz thread(s), 0-99 (0: normal scheduling, the
    # default). Like ros2_control's thread_priority (50); needs an rtprio limit or
    # CAP_SYS_NICE, else the node warns and runs normally. Read-only.
    thread_priority: 0
