"""Model-based 6-DoF visual tracker of the pushed object."""

# Raised whenever tracking the same images would give other poses: cached tracked trial pools are
# keyed by it (`pushcell track --version` prints it, pushes.json records it). 2: the pose fit's
# Gauss-Newton compiled (edges._gauss_newton: the same steps, which may stop one iteration apart
# at the convergence tolerance). 3: the first pose found is taken upright among the resting poses
# where an upright one fits about as well (trial_tracking._upright_frame), and the resting-pose search
# keeps more candidates and ranks them by their silhouettes too (initialization.RestingPoseSearch).
# 4: `pushcell track` re-checks the pose once the object is at rest after a fast turn
# (TrackerSettings.settle_recheck_deg).
TRACKER_VERSION = 4
