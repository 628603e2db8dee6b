"""The robot: its Pinocchio model, kinematics and exact geometry (the lowest layer above the core)."""
