# The box of Experiment 5 (thesis Sec. 5.4.3.1): an 8 cm cube of 100 g.
kind: box
dimensions:
  size_x: 0.08
  size_y: 0.08
  size_z: 0.08
mass: 0.1
