# Parameters of the H-infinity-region PI tuner node (ros2 run flexarm_ros tuner --ros-args
# --params-file ...), sec. 3.7 of Goubej et al. 2021. Call the std_srvs/Trigger service
# /tuner/tune: it reads the notch/low-pass/sample rate of target_node, tunes kp, ki for the plant
# set, verifies them and sets gains.p and gains.i of the target in one atomic request.
# The result (gains, norms per plant, region envelope) is on /tuner/result (std_msgs/String JSON,
# transient local) and in the parameters result.*.
tuner:
  ros__parameters:
    constraints: ["S:1.4"]         # ||S||_inf < 1.4 (eq. 48); also T:..., PS:..., CS:...
    criterion: max_ki              # max_ki (eq. 35) | max_ki_gain_margin | center
    gain_margin: 0.0               # upward gain-margin floor (factor > 1); 0 = none
    robust: false                  # FRF confidence discs (FRF plants only)
    discrete: true                 # design the discrete loop (ZOH plant, Tustin PI) at the
                                   # target's sample rate
    target_node: velocity_controller
    timeout: 5.0                   # [s] wall time for the target's parameter services
    plants:                        # read-only but frf_files: the plant set is loaded at start-up
                                   # and again by ~/load_frf (set frf_files first)
      family: true                 # the ROM family of plant_config's model block (eq. 46)
      plant_config: ""             # "" = the installed config/plant_sim.yaml
      # model_files: [a.npz, b.npz]   NPZ plant files (torque -> motor_velocity)
      # frf_files: [frf_180.npz]      FRF files (flexarm_ros.io.frf_file); live, see ~/load_frf
      frf_topic: ""                # live FRF, e.g. frf_estimator/frf; "" = none
      confidence: 0.95             # level of the FRF confidence discs
