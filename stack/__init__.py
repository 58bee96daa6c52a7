"""The robot's own software: localization, planning and control, each a thin process over `stack.core`."""
