# Parameters of the frf_estimator node (ros2 run flexarm_ros frf_estimator --ros-args
# --params-file ...): non-parametric FRF, eqs. (21)-(28) of Goubej et al. 2021, from
# joint_states (u = effort of the next sample, y = velocity), accel (y = linear_acceleration.y)
# and the excitation (excitation/signal, excitation/design). SI units.
frf_estimator:
  ros__parameters:
    outputs: [motor_velocity, arm_acceleration]   # FRF rows, read-only
    reference: excitation        # excitation: P = S_yr/S_ur (closed loop) | none: Ybar/Ubar
    transient_periods: -1        # periods discarded; -1 = the excitation's
    periods: -1                  # averaged periods until final + saved; -1 = all played, 0 = until stop
    min_input_snr: 10.0          # LOW_INPUT_SNR flag threshold (M |U|^2 / sigma_U^2)
    output_file: ""              # FRF file (.npz, flexarm_ros.io.frf_file) written when final / ~/save
    load_position: .nan          # [m] stored in the FRF file; NaN = ask load_position_node
    load_position_node: ""       # e.g. /plant_sim: its load_position parameter is read per measurement
    timing_mode: real_time       # = the plant's: reliable inputs in lock_step, best effort in
                                 # real_time (flexarm_ros.io.loop_topics), read-only
    queue_depth: 100000          # history depth of the input subscriptions: the backlog (in
                                 # samples) the node may fall behind the loop without a loss
    max_reorder: 200             # [samples] a sample is dropped once one this much later is complete
