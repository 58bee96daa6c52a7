"""Hardware-in-the-loop emulator of the two-axis ODrive motor controller, its motors and encoders, and the vehicle."""
