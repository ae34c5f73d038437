# 3-PRS kinematic parameters (radians, metres)
alpha: 2.0943951023931953
beta: 4.1887902047863905
r_p: 0.1
l:
- 0.3
- 0.3
- 0.3
gamma:
- 0.5235987755982988
- 0.5235987755982988
- 0.5235987755982988
d0:
- 0.1
- 0.1
- 0.1
description: 'Design-drawing 3-PRS robot (docs/design.md section 6): the calibrator starts
  here.'
