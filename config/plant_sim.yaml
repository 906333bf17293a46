# Parameters of the ROM simulator node (ros2 run flexarm_ros plant_sim --ros-args --params-file ...).
# SI units: m, rad, s, N m; frequencies in rad/s unless the name says Hz.
plant_sim:
  ros__parameters:
    sample_rate: 5000.0            # [Hz], the paper's EtherCAT loop rate
    timing_mode: real_time         # real_time | lock_step; decides the loop topics' QoS
                                   # (flexarm_ros.io.loop_topics: every node of the graph gets
                                   # the same value from the launch files and flexarm demo)
    lock_step:
      timeout: 1.0                 # [s] wall time
    model:
      kind: rom                    # rom (ROM family below) | multibody (Exudyn model of bench_file)
      bench_file: ""               # multibody: "" = the installed bench-arm file (its drive/sensors)
      arm_file: ""                 # "" = the installed config/arm.yaml
      plant_file: ""               # NPZ plant file instead of the analytical ROM family
      positions: [0.18, 0.185, 0.19, 0.195, 0.2]   # [m] load-mass grid (eq. 46)
      n_modes: 11                  # flexible modes kept (balanced selection)
      damping: 0.015               # modal damping ratio
      cutoff: .inf                 # [rad/s] modal truncation
      actuator_bandwidth: 5026.548245743669   # [rad/s] = 2*pi*800 Hz current loop
      actuator_damping: 0.7
    load_position: 0.19            # [m], live
    command_limit: 28.8            # [N m] commands beyond are rejected
    command_timeout: 0.05          # [s] real time: no valid command this long -> zero torque; 0 = off
    realism:
      encoder_bits: 20             # bits/rev (0 = off)
      position_noise_std: 0.0      # [rad]
      velocity_noise_std: 0.0      # [rad/s]
      accel_noise_std: 0.0         # [m/s^2]
      accel_range: 490.3325        # [m/s^2] = 50 g
      torque_limit: 14.4           # [N m] peak
      coulomb_friction: 0.0        # [N m]
      viscous_friction: 0.0        # [N m s/rad]
      seed: 0
