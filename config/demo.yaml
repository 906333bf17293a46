# Per-node overrides used by `flexarm demo` (passed as a second --params-file after each node's
# own config/<node>.yaml), and the demo's own settings (block flexarm_demo).
# timing_mode and sample_rate are not set here: `flexarm demo` (lock_step, --real-time) and the
# launch files pass one value of each to every node (flexarm_ros.io.loop_topics.graph_parameters).
# SI units: m, rad, s, N m; Hz only where a name says so.
plant_sim:
  ros__parameters:
    lock_step:
      timeout: 20.0                 # [s] wall time; a controller stalled on a busy machine costs
                                    # time, not a sample with the held command
    realism:
      encoder_bits: 20              # the paper's encoder
      velocity_noise_std: 0.002     # [rad/s] white noise on the velocity measurement
      accel_noise_std: 0.05         # [m/s^2] white noise on the accelerometer
      seed: 1
velocity_controller:
  ros__parameters:
    gains:                          # conservative starting gains (low bandwidth, stable on the
      p: 0.05                       # whole ROM family); the tuner replaces them
      i: 0.02                       # (Ms = 1.22 on every member of the ROM family)
    additive_input:
      synchronous: true             # the excitation of sample k is applied at sample k
      timeout: 10.0                 # [s] wall time (lock-step: waiting costs nothing)
    watchdog:
      timeout: 2.0                  # [s] wall time; lock-step stalls are not sensor loss
    stability:
      model: family                 # reject gains that destabilise any ROM of the family
    state:
      publish_every: 0              # ~/state off until the validation (the demo sets 1 there):
                                    # the FRFs do not need it, and a per-sample message to the
                                    # recorder costs the lock-step loop time
excitation:
  ros__parameters:
    lead_samples: 20                # values published 4 ms of sim time ahead: the controller
                                    # finds them buffered, so the excitation is off the loop's
                                    # critical path (plant_sim -> controller -> plant_sim); kept
                                    # small: a first burst lost to a late DDS match costs the
                                    # controller a timeout per value
    band_hz: [2.0, 2490.0]          # [Hz] up to just below Nyquist (2500 Hz): the tuner's discrete
                                    # Nyquist test needs the FRF up to pi/T; arm modes ~45, ~265 Hz,
                                    # coupling 420 Hz
    period_samples: 2500            # 0.5 s period, 2 Hz line spacing at 5 kHz
    spacing: linear
    line_step: 1
    phases: crest_factor
    rms: 0.5                        # [N m]
    periods: 4                      # averaged periods M
    transient_periods: 2
tuner:
  ros__parameters:
    constraints: ["S:1.399"]        # Ms = ||S||_inf < 1.4 on every measured plant (eq. 48),
                                    # less 0.07 %: the 12.57 rad/s lines sample the ~49 rad/s
                                    # wide coupling-mode peak of |S| (2690 rad/s), and between
                                    # them the ROM's peak was 0.04 % above the lines' (1.4004
                                    # against 1.3999); the summary reports both
recorder:
  ros__parameters:
    storage: mcap
    topics:                         # config/recorder.yaml's list without /clock: in lock-step
      - joint_states                # the sample stamps are the simulated time, and a /clock
      - accel                       # message per sample would cost the loop time
      - torque_cmd
      - velocity_setpoint
      - excitation/signal
      - excitation/design
      - velocity_controller/state
      - frf_estimator/frf
      - tuner/result
      - plant_sim/status
      - /parameter_events
flexarm_demo:
  ros__parameters:
    load_positions: [0.18, 0.185, 0.19, 0.195, 0.2]   # [m] the paper's grid (eq. 46)
    start_timeout: 90.0             # [s] wall time for the nodes to come up
    identification_timeout: 600.0   # [s] wall time per experiment
    low_frequency:                  # a second experiment per load position (excitation
                                    # parameters, set for it): the low-frequency |S| peak of the
                                    # tuned PI loop on the rigid body (omega ~ sqrt(ki / J),
                                    # 2.9 rad/s at 200 mm, half-power width 9.4 rad/s) lies
                                    # below the main grid's first line (2 Hz = 12.57 rad/s):
      period_samples: 12500         # 2.5 s period: lines 0.4 Hz = 2.51 rad/s apart, the first
                                    # below the peak and at least two within its width
      band_hz: [0.4, 4.0]           # [Hz] up to the main grid (merged per position below it)
      periods: 2                    # averaged periods M (the variance needs two)
      transient_periods: 1          # the starting loop's slowest pole decays in ~1.3 s
    settle_time: 3.0                # [s] sim time with the tuned gains before the velocity
                                    # step: its offline prediction starts from equilibrium, and
                                    # with 0.5 s the residual motion left by the identification
                                    # gave a mean error of +0.002 rad/s in the first second
                                    # (e_rms 0.00224 -> 0.00201 rad/s, noise 0.002)
    step_amplitude: 10.0            # [rad/s] velocity step
    step_duration: 4.0              # [s] sim time recorded after each step (the tuned loop
                                    # settles to 2 % in about 4.2 s)
    disturbance_settle_time: 4.0    # [s] sim time after the step's record before the
                                    # disturbance: its offline prediction starts from
                                    # equilibrium, and 4.5 s after the step the loop still
                                    # rings by 0.17 rad/s pk-pk (8 s after: 0.005)
    disturbance_amplitude: 1.0      # [N m] input-disturbance step (7 % of the 14.4 N m peak)
