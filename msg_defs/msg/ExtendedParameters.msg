# The 36 parameters of the extended kinematic model of a 3-PRS parallel manipulator: per branch
# (1, 2, 3) a rail line, the revolute axis' deviations, leg length, encoder offset and platform
# joint. Arrays of 3 list the branches in order; arrays of 9 list x, y, z of branch 1, then of
# branch 2, then of branch 3. The frames are those of the gauge convention (docs/design.md
# section 8).

float64[9] a       # a point of each rail line, x y z per branch, metres, base frame
float64[3] theta   # rail azimuths about the base z axis, radians
float64[3] gamma   # rail inclinations above the base plane, radians
float64[3] tilt    # revolute axis tilts from the nominal axis, radians
float64[3] yaw     # revolute axis yaws from the nominal axis, radians
float64[3] l       # leg lengths, revolute joint to spherical joint, metres
float64[3] d0      # encoder offsets: distance along the rail at zero encoder reading, metres
float64[9] p       # platform joints, x y z per branch, metres, platform frame
