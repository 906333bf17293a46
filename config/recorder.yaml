# Parameters of the bag recorder node (ros2 run flexarm_ros recorder --ros-args --params-file ...).
# Times in seconds of wall time; sizes in bytes.
recorder:
  ros__parameters:
    topics:                        # relative names resolve in the node's namespace
      - joint_states               # sensor_msgs/JointState, encoder
      - accel                      # sensor_msgs/Imu, arm accelerometer
      - torque_cmd                 # sensor_msgs/JointState, effort[0] = torque [N m]
      - velocity_setpoint
      - excitation/signal
      - excitation/design          # std_msgs/String, JSON
      - velocity_controller/state
      - frf_estimator/frf
      - tuner/result
      - /clock                     # rosgraph_msgs/Clock (lock-step simulation)
      - plant_sim/status           # std_msgs/String, JSON
      - /parameter_events          # rcl_interfaces/ParameterEvent: gains and filters in force
    topic_types: [""]              # optional "topic=pkg/msg/Type"; others discovered from the graph
    output: ""                     # bag directory; "" = flexarm_<date>-<time>
    storage: mcap                  # mcap | sqlite3
    compression: none              # none | zstd | lz4 (MCAP chunks)
    autostart: true                # record from the start; else call ~/start
    flush_period: 0.1              # [s] crash loss window
    discovery_period: 0.5          # [s] graph look-ups for topics not yet seen
    qos_depth: 1000                # history depth of the recording subscriptions
    chunk_size: 1048576            # [bytes] MCAP chunk size
    fsync: false                   # fsync at each flush (power-loss safety)
