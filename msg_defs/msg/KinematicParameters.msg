# The 12 kinematic parameters of a 3-PRS parallel manipulator, in the order used everywhere:
# k = [alpha, beta, r_p, l1, l2, l3, gamma1, gamma2, gamma3, d01, d02, d03].
# Branch indices are 0, 1, 2 (branch i carries the actuated joint i); branch 0 has azimuth 0.

float64 alpha      # azimuth of branch 1 about the base z axis, radians (nominal 2*pi/3)
float64 beta       # azimuth of branch 2 about the base z axis, radians (nominal 4*pi/3)
float64 r_p        # radius of the circle through the platform's spherical joints, metres
float64[3] l       # leg lengths, revolute joint to spherical joint, branches 0-2, metres
float64[3] gamma   # rail inclinations above the base plane, branches 0-2, radians
float64[3] d0      # encoder offsets: distance along the rail at zero encoder reading, metres
