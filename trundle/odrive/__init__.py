"""The ODrive CAN Simple protocol (firmware 0.5.x subset), defined by the DBC file beside this package."""
