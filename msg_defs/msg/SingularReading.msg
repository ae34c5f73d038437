# One singular reading: the released joint's encoder value where it stopped and turned back
# (zero velocity at a direct kinematic singularity), with the two locked joints' values.

std_msgs/Header header   # stamp = time of the fitted peak (from joint-state stamps), seconds
uint8 released_joint     # index of the released joint, 0, 1 or 2 (no unit)
float64[3] position      # encoder readings q of joints 0-2 at the peak, metres
float64 fit_rms          # RMS residual of the polynomial in time fitted to the released joint around
                         # the peak (degree 4 by default; detector parameter fit_degree, 2-4), metres
uint32 samples_used      # number of joint samples in that fit (count)
float64 peak_std         # standard error of the fitted peak value, metres (>= 0); NaN if unknown
uint64 sequence          # number of this reading in the detector's output, from 1; 0 if unnumbered
