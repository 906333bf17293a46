# Parameters of the excitation node (ros2 run flexarm_ros excitation --ros-args --params-file ...):
# the periodic multisine of eq. (20), Goubej et al. 2021, played sample-synchronously with the
# encoder stream joint_states (sample k = stamp * sample_rate; value of sample k =
# design.sample(k - k0) during an experiment started at k0, 0 otherwise).
# SI units; frequencies in Hz only where the name says so (band_hz).
excitation:
  ros__parameters:
    sample_rate: 5000.0          # [Hz] must equal the plant's / drive's sample rate, read-only
    timing_mode: real_time       # = the plant's (QoS of joint_states), read-only
    injection: torque            # torque (controller's additive torque, excitation/signal)
                                 # | velocity_setpoint (the controller's velocity_setpoint), read-only
    # --- design (changes take effect at the next ~/start) ---
    band_hz: [5.0, 500.0]        # [Hz] excited band [f_lo, f_hi]
    period_samples: 5000         # N: grid sample_rate/N = 1 Hz, period 1 s
    spacing: linear              # linear | log | odd | random_odd
    line_step: 1                 # linear: every line_step-th bin
    lines_per_decade: 50.0       # log spacing density
    group_size: 3                # random_odd: one of every group_size odd lines left out
    phases: crest_factor         # crest_factor (seconds to compute at N = 5000) | schroeder | random
    rms: 0.5                     # [N m or rad/s] RMS limit; 0 = none
    peak: 0.0                    # [N m or rad/s] peak limit; 0 = none (the tighter one is met)
    seed: 0                      # random phases / random_odd lines
    design_file: ""              # JSON design (MultisineDesign.to_json) instead of the above
    # --- experiment ---
    periods: 10                  # averaged periods M
    transient_periods: 3         # periods played first and discarded by the estimator
    lead_samples: 1              # publish the value of sample k on receipt of sample k - lead
    publish_idle: true           # publish 0 for samples outside an experiment
    autostart: false             # start an experiment when the node starts (else ~/start)
