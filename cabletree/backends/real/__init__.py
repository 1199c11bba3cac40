"""The hardware backend: UR5 via ur_rtde, Dynamixel grippers, GelSight cameras (DESIGN §12)."""
