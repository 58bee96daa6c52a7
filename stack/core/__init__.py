"""Pure, deterministic math of the stack (chapter 11). Never imports zenoh, can, mcap or rerun.

Derivations: docs/kinematics.md, docs/planning.md, docs/control.md
"""
