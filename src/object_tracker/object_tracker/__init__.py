"""Model-based 6-DoF visual tracker of the pushed object."""
