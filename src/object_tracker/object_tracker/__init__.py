"""Model-based 6-DoF visual tracker of the pushed object."""

# Raised whenever tracking the same images would give other poses: cached tracked trial pools are
# keyed by it (`pushcell track --version` prints it, pushes.json records it).
TRACKER_VERSION = 1
