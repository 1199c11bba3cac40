# A slow, noisy set-up for the simulator (cabletree.faults.SimFaults; every field optional).
#   cabletree run trees/follow_cable.yaml --cable usb_nylon --faults examples/faults.yaml
#   cabletree bench controllers --faults examples/faults.yaml --out bench-faulty
tactile_drop: 0.1          # share of tactile frames lost (both sensors)
tactile_latency_s: 0.05    # capture-to-availability delay of each frame
tactile_noise_sigma: 5     # image noise, grey levels, added to the sensor's own
gripper_lag_s: 0.03        # delay before a gripper command reaches the servo
arm_noise_m_s: 0.002       # std of a random TCP velocity error while moving (0.1 s correlation)
arm_speed_scale: 0.95      # share of the commanded TCP velocity the arm realises
