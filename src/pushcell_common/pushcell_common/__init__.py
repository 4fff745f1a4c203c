"""Shared, ROS-free core of the PushCell cell: rigid-body math, object shapes, trial bags, CLI."""
