# "The arm on the bench": the parameters of the built machine, for the independent multibody
# plant (flexarm_ros/multibody, Exudyn) only. It plays the real stage that the design chain has
# never seen (issue 15): arm.yaml, the ROM family, the tuner and the analysis must NOT read this
# file (test/multibody/test_bench_arm_file.py checks that only flexarm_ros/multibody refers to it).
#
# Same names as config/arm.yaml in `arm`; what only a built machine has is under `multibody`.
# Every value differs from the nominal design the way a built machine does; the reason is given
# beside it. SI units: m, kg, N m, rad, s; rad/s unless a name says Hz.
/**:
  ros__parameters:
    arm:
      hub_inertia: 0.00246              # +2.5 %: clamp screws and balancing holes not in the CAD value
      arm_length: 0.235                 # free length as measured from the clamp (nominal)
      mass_per_length: 0.7312           # +2 %: strip thickness at the upper tolerance, paint
      flexural_rigidity: 12.03          # -3 %: E of the delivered strip, thickness tolerance (I ~ t^3)
      payload_mass: 1.049               # as weighed (nominal)
      payload_position: 0.1935          # +3.5 mm: the mounting holes sit off the nominal 190 mm
      payload_inertia: 0.0              # point mass as in the design (the plant supports J_p > 0)
      sensor_position: 0.232            # accelerometer centre 3 mm inboard of the tip (its housing)
      elements: 8                       # ANCF cable elements (the plant's own mesh)
      rotor_inertia: 1.5e-4             # J_m from the motor datasheet (Table 1)
      # Shaft/hub clamp and key are softer than the solid-shaft value the design assumed: the
      # paper found its model too stiff (sec. 3.9). 760 instead of 982.5 N m/rad moves the
      # coupling mode from 2640 to about 2320 rad/s.
      coupling_stiffness: 760.0
    multibody:
      stage:
        axial_rigidity: 1.699e+7        # E*S = 190.3 GPa * 8.9274e-5 m^2 (nominal strip)
        stiffness_damping: 2.8e-5       # beta [s]: zeta = 1.5 % at 171 Hz (sec. 3.9)
        # Flexible base frame / motor stator as the reaction path of the torque (the unmodelled
        # base-frame bending near 1 kHz, sec. 3.2): sqrt(7.28e5 / 0.02) = 6033 rad/s = 960 Hz.
        base_inertia: 0.02
        base_stiffness: 7.28e+5
        base_damping_ratio: 0.02        # welded steel frame with bolted joints
      drive:
        torque_limit: 14.4              # drive peak torque (Table 1)
        delay_samples: 1                # one sample of computation/transport delay
        current_bandwidth: 5026.5       # 800 Hz current loop (2nd order)
        current_damping: 0.7
        coulomb_friction: 0.02          # motor bearings and seal [N m]
        static_friction: 0.03           # breakaway torque (Stribeck peak) [N m]
        stribeck_velocity: 0.05         # [rad/s]
        viscous_friction: 2.0e-4        # [N m s/rad]
        friction_smoothing: 0.05        # tanh regularisation of the sign [rad/s]
        ripple_amplitude: 0.005         # cogging torque [N m]
        ripple_order: 24                # 12-slot / 8-pole motor: 24 cogging periods per turn
        ripple_phase: 0.4
        encoder_bits: 20                # 20-bit encoder (Table 1)
        encoder_offset: 0.0012          # encoder zero is not the arm's zero [rad]
        velocity_noise_std: 0.002       # drive's velocity estimate [rad/s]
        accel_range: 490.3325           # +-50 g accelerometer
        accel_noise_std: 0.05           # [m/s^2]
        accel_bias: 0.08                # zero-g offset [m/s^2]
        accel_gain: 1.015               # sensitivity 1.5 % above the calibration sheet
        seed: 7
      integrator:
        sample_time: 2.0e-4             # 5 kHz drive sample rate
        max_frequency: 5000.0           # accurate to 0.1 % period error up to here (10 sub-steps)
        period_tolerance: 1.0e-3
        substeps: 0                     # 0 = automatic from the two lines above
        spectral_radius: 0.9
        newton_absolute_tolerance: 1.0e-6
        newton_relative_tolerance: 1.0e-10
        jacobian_update_per_step: false   # one Jacobian per sample (modified Newton)
