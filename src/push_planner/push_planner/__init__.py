"""Golem-style kinematics, IK, path planning and push trajectories for the Katana."""
