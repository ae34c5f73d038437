# Progress of the calibrator, published while it collects readings and while it solves, and
# repeated while idle at a low rate (parameter progress_rate_hz); the publisher is transient
# local, so a late subscriber gets the latest report at once.

uint8 IDLE=0          # no readings collected yet
uint8 COLLECTING=1    # collecting singular readings, no solve running
uint8 RUNNING=2       # Levenberg-Marquardt identification in progress
uint8 SUCCEEDED=3     # last identification converged; parameters published
uint8 FAILED=4        # last identification failed; see message

std_msgs/Header header   # stamp = time this progress report was made, seconds
uint8 state              # one of the constants above (no unit)
uint32 readings          # singular readings collected so far (count)
uint32 iteration         # solver iterations (Jacobian evaluations) so far, 0 when not solving (count)
float64 cost             # current cost 0.5 * sum(residual^2) of the readings' unweighted residuals,
                         # square metres;
                         # NaN when no evaluation stands behind it (before the first one)
float64 rms_residual     # current RMS of predicted minus measured singular readings, metres;
                         # NaN when no evaluation stands behind it (before the first one)
string message           # human-readable detail (warnings, failure reason); may be empty
