"""CAN <-> Zenoh bridge: ODrive CAN Simple frames in, ROS 2 messages out, and wheel commands back."""
