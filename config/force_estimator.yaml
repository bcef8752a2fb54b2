# force_estimator node parameters: the estimator (docs/ros.md). The key '/**' applies them to the
# node under any name and in any namespace (ros2 run ... --ros-args -r __ns:=/cell1 -r
# __node:=other_name --params-file this.yaml). Generated from pipeline.PipelineConfig and
# nodes.settings.EstimatorNodeSettings; a default is changed there, then regenerated:
# python -m grinding_force_estimator.nodes.settings --write config
/**:
  ros__parameters:
    # Model file (gfe train output); empty = the shipped fused estimator
    # (share/grinding_force_estimator/models/fused.npz) (read-only)
    model_path: ''
    # Period of the /diagnostics status [s] (range [0.05, 60.0]; read-only)
    diagnostics_period: 1.0
    # Input QoS reliability: best_effort (SensorDataQoS, REP 2003: accepts reliable and best-effort
    # publishers) or reliable (lossless bag replay) (one of best_effort, reliable; read-only)
    input_reliability: 'best_effort'
    # Input queue depth [messages] (range [1, 100000]; read-only)
    input_depth: 50
    # Output queue depth [messages] (range [1, 100000]; read-only)
    output_depth: 100
    # SCHED_FIFO priority of the node's input thread (the 1 kHz wait-set loop), 0-99 (0: normal
    # scheduling). Like ros2_control's thread_priority (50); needs an rtprio limit or CAP_SYS_NICE,
    # else the node warns and runs normally (range [0, 99]; read-only)
    thread_priority: 0
    # CPU the input thread runs on (e.g. one kept free with isolcpus); -1: any. Not permitted or no
    # such CPU: the node warns and runs unpinned (range [-1, 1023]; read-only)
    input_cpu: -1
    # Expected input rate [Hz]; must equal the model's sample rate (range [1.0, 100000.0];
    # read-only)
    sample_rate_hz: 1000.0
    # Output until the 512-sample buffer is full (after start and every reset): lowpass = the
    # low-passed force.z minus the tare/bias, none = publish nothing (one of lowpass, none;
    # changeable at run time)
    warmup: 'lowpass'
    # Publish every k-th output (every sample is still estimated) (range [1, 1000]; changeable at
    # run time)
    decimation: 1
    # The five other axes: raw = copied from the input, lowpass = low-passed at lowpass_cutoff_hz
    # (one of raw, lowpass; changeable at run time)
    passthrough: 'lowpass'
    # Cut-off of the pass-through low-pass, and of the warm-up and fallback low-pass of window
    # models (lpf and fused models use their own, from the model file) [Hz] (range [0.01, 400.0];
    # read-only)
    lowpass_cutoff_hz: 5.0
    # A stamp gap (or jump back) above this resets the buffer and warms up again [s] (range [0.001,
    # 10.0]; read-only)
    max_gap: 0.05
    # No input for this long on the arrival clock (the stream stopped, or this node was stalled)
    # also resets and warms up again, even if the stamps continue (a paused simulator) [s] (range
    # [0.01, 60.0]; read-only)
    max_silence: 0.25
    # Output when the self-diagnosis finds the estimate invalid: fallback = the low-passed force.z
    # minus the learned bias (fused) or the tare offset (others), estimate = the model anyway
    # (never at a wrong input rate), none = publish nothing (one of fallback, estimate, none;
    # changeable at run time)
    invalid_output: 'fallback'
    # |force x, y or z| above this is a saturated sensor: invalid, fallback [N] (range [0.1,
    # 1000000.0]; changeable at run time)
    saturation_n: 1000.0
    # A stamp interval within this fraction of the period counts as on-rate; fewer than half of the
    # last second on-rate is a rate mismatch (range [0.01, 0.99]; read-only)
    rate_tolerance: 0.25
    # Largest difference between the MS estimate and the low-passed force.z (minus the tare or
    # learned bias) that a sensor error can explain; beyond it the estimate is implausible:
    # invalid, fallback, and the bias does not learn from it. 0 = from the model file
    # (training.plausibility_n, else 4 N); .inf = off [N] (>= 0.0; changeable at run time)
    plausibility_n: 0.0
    # ~/tare is refused when the newest input sample is older than this (the stream stopped) [s]
    # (range [0.001, 60.0]; changeable at run time)
    tare_max_age: 0.1
