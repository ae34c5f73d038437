# 3-PRS kinematic parameters (radians, metres)
alpha: 2.0996310901491784
beta: 4.185299546282402
r_p: 0.1015
l:
- 0.302
- 0.2985
- 0.301
gamma:
- 0.5288347633542818
- 0.5201081170943102
- 0.5279620987282846
d0:
- 0.10200000000000001
- 0.099
- 0.1015
description: 'The simulated robot''s true parameters: a few mm / tenths of a degree
  off nominal. Only driver_sim reads this file; it never reaches the calibrator.'
