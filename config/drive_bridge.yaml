# Parameters of the CiA 402 drive bridge (ros2 run flexarm_ros drive_bridge --ros-args --params-file ...).
# A drop-in for plant_sim: same joint_states / accel / torque_cmd topics, SI units.
# SI units: m, rad, s, N m; drive units are converted with the scaling.* values, which must match the
# drive (these defaults match config/cia402_drive.eds and the emulated drive of the tests).
drive_bridge:
  ros__parameters:
    can:
      interface: socketcan         # socketcan on hardware; virtual / udp_multicast for the emulator
      channel: can0
      bitrate: 0                   # [bit/s], 0 = as set by `ip link set can0 type can bitrate ...`
      port: 0                      # udp_multicast only (0 = python-can's default)
    node_id: 1
    eds_file: ""                   # "" = the installed config/cia402_drive.eds
    mode: cst                      # cst: torque_cmd → 0x6071; csv: velocity_cmd → 0x60FF (drive's PI loop)
    sample_rate: 1000.0            # [Hz] SYNC / loop rate (1 kHz: 4 frames per cycle on a 1 Mbit/s bus)
    timing_mode: real_time         # real_time (hardware) | lock_step (emulated drive only);
                                   # decides the loop topics' QoS (flexarm_ros.io.loop_topics)
    lock_step:
      timeout: 1.0                 # [s] wall time
    auto_enable: true              # go to Operation Enabled (with fault reset) at start-up
    scaling:
      counts_per_rev: 1048576.0    # 0x6064 counts per revolution (20-bit encoder)
      velocity_unit: 5.992112452678286e-06   # [rad/s] per unit of 0x606C/0x60FF (1 count/s)
      rated_torque: 0.0            # [N m] = 1000 per mille of 0x6071/0x6077; 0 = read 0x6076
      accel_unit: 0.001            # [m/s^2] per unit of the accelerometer object
    accel:
      object: "0x2100:00"          # accelerometer object mapped into TPDO2 ("" = no accel topic)
    command_limit: 28.8            # [N m] commands beyond are rejected (as plant_sim), live
    limits:
      torque: 14.4                 # [N m] sent torque clamp (also written to 0x6072)
      velocity: 300.0              # [rad/s] CSV clamp; CST cuts accelerating torque beyond
    watchdog:
      command_timeout: 0.05        # [s] no torque_cmd → zero torque
      quick_stop_delay: 0.1        # [s] then → quick stop (re-enable with ~/enable)
      feedback_timeout: 0.05       # [s] no TPDO after a SYNC → zero torque, quick stop
    gains:                         # drive velocity loop (CSV); .nan = keep and read the drive's
      p: .nan                      # [N m s/rad]
      i: .nan                      # [N m/rad]
      p_object: "0x2000:01"
      i_object: "0x2000:02"
      p_scale: 10000.0             # drive units per N m s/rad
      i_scale: 1000.0              # drive units per N m/rad
