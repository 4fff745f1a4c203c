# Shape and mass of a rigid object the cell pushes. The field list must stay exactly
# "string kind, float64[] dimensions, float64 mass": trial bags carry its type hash.
#
# kind "box": dimensions = [size_x, size_y, size_z] (m); body frame at the box centre,
#   axes along its edges.
# kind "polyflap": two flat rectangular flanges joined along a common edge (the hinge);
#   dimensions = [upright_width, upright_height, bottom_width, bottom_length, thickness,
#                 angle, offset, shift]
#   body frame origin at the midpoint of the upright flange's hinge edge, x along the hinge,
#   the bottom flange extending along +y in the body x-y plane with its top face at z = 0,
#   the upright flange rising from the hinge in direction (0, cos(angle), sin(angle)),
#   angle in (0, pi) rad (pi/2 is the standard polyflap),
#   offset = shift of the bottom flange along x (m),
#   shift = position of the upright flange along the bottom flange: the bottom flange spans
#   y in [-shift, bottom_length - shift] (m).
#   Standard polyflap: [0.1, 0.1, 0.1, 0.1, 0.004, pi/2, 0, 0].
string kind
float64[] dimensions
# Total mass (kg).
float64 mass
