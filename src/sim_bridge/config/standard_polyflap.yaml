# The standard polyflap of the thesis: two 0.1 m square flanges, 4 mm sheet, at right angles.
kind: polyflap
dimensions:
  upright_width: 0.1
  upright_height: 0.1
  bottom_width: 0.1
  bottom_length: 0.1
  thickness: 0.004
  angle: 1.5707963267948966
  offset: 0.0
  shift: 0.0
mass: 0.1
