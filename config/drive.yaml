# Per-node overrides of the drive graph (launch/flexarm_drive.launch.py passes this file after
# each node's own config/<node>.yaml): what must differ at the drive's sample rate
# (config/drive_bridge.yaml sample_rate, 1000 Hz; the launch passes that one rate to every node)
# from the 5 kHz defaults of the other files. SI units; frequencies in Hz only where a name says so.
velocity_controller:
  ros__parameters:
    lowpass:
      frequency: 2500.0             # [rad/s] filter frequencies must lie below 0.9 pi sample_rate
                                    # (2827 rad/s at 1 kHz; velocity_controller.yaml's 4750 is for
                                    # 5 kHz); the notch (2640 rad/s) fits
    state:
      publish_every: 1              # ~/state every sample: a recorded bag holds the closed-loop
                                    # tests for `flexarm analyze`
excitation:
  ros__parameters:
    band_hz: [1.0, 450.0]           # [Hz] below the 500 Hz Nyquist frequency of 1 kHz
    period_samples: 1000            # 1 s period, 1 Hz line spacing at 1 kHz
