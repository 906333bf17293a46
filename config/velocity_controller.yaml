# Parameters of the velocity controller node (ros2 run flexarm_ros velocity_controller --ros-args
# --params-file ...): PI x notch x 2nd-order Butterworth low-pass of eq. (47), Goubej et al. 2021.
# SI units: rad, s, N m; frequencies in rad/s unless the name says rate (Hz).
#
# Starting gains: conservative, NOT the paper's kp = 74.9, ki = 188.2 (tuned for the paper's
# plant). For the analytical ROM family of config/arm.yaml + config/plant_sim.yaml (5 members,
# 180-200 mm, total inertia about 0.044 kg m^2) the discrete loop with these filters is stable for
# kp < 0.545 (ki -> 0) and, at kp = 0.15, for ki < about 165. kp = 0.15, ki = 0.3 (PI zero at
# 2 rad/s, below the ~3.4 rad/s crossover) keep every closed-loop pole inside |z| < 0.99969 on all
# five members, stay stable with both gains doubled, and give max |S| = 1.63 (the peak sits at
# the 2640 rad/s coupling mode and grows with kp; below 100 rad/s max |S| = 1.03); a set-point
# step overshoots 24 % and reaches 90 % in 0.38 s (the 200 mm member). Checked by
# test/nodes/test_velocity_controller_node.py. Re-tune with the H-infinity region tuner
# (flexarm_ros.control.hinf_region) for a real design.
velocity_controller:
  ros__parameters:
    sample_rate: 5000.0              # [Hz] loop rate (the paper's 5 kHz) = the plant's, read-only
    timing_mode: real_time           # = the plant's (QoS of the loop topics), read-only
    timer_rate: 0.0                  # [Hz] own update timer; 0 = event-driven on joint_states
    gains:                           # names as ros2_controllers' pid_controller
      locked: false                  # true: design changes only with gains.unlock = gains.token (tuner)
      p: 0.15                        # kp [N m s/rad]
      i: 0.3                         # ki [N m/rad]
      u_clamp_max: 14.4              # [N m] drive peak torque (Table 1)
      u_clamp_min: -14.4             # [N m]
      antiwindup_strategy: back_calculation   # none | back_calculation | conditional_integration
      tracking_time_constant: 0.0    # [s] back-calculation Tt; 0 = max(kp/ki, 10 T)
    notch:                           # sec. 3.7: actuator-arm bending mode
      frequency: 2640.0              # [rad/s] omega_n; 0 = no notch
      zero_damping: 0.05             # zeta_z (depth zeta_z/zeta_p = 0.1 = -20 dB)
      pole_damping: 0.5              # zeta_p (-3 dB width 2 zeta_p omega_n = 2640 rad/s)
    lowpass:
      frequency: 4750.0              # [rad/s] omega_f, 2nd-order Butterworth; 0 = none
    stability:
      model: family                  # family (ROM family) | path of an NPZ plant file | none = off (warned)
      margin: 0.0                    # required: every closed-loop pole |z| < 1 - margin
    watchdog:
      timeout: 0.1                   # [s] wall time without encoder samples -> zero torque; 0 = off
    additive_input:                  # torque_offset (excitation / disturbance at the output)
      synchronous: false             # true: apply the value stamped with each sample (lock-step)
      timeout: 0.1                   # [s] wall time to wait for a sample's value (synchronous)
    reference:
      profile: topic                 # topic (velocity_setpoint) | step (built-in test signal)
      step_time: 0.0                 # [s] step: samples stamped >= step_time get the amplitude
      amplitude: 0.0                 # [rad/s] step height
      limit: 1256.6370614359173      # [rad/s] |set-point| bound: 12 000 rpm (Table 1); read-only
    state:
      publish_every: 1               # ~/state every N-th sample; 0 = off
