# 3-PRS kinematic parameters, extended model (radians, metres)
model: extended
branches:
- a:
  - 7.466385398305865e-06
  - -9.058231361320615e-05
  - 9.740839898239951e-05
  theta: 0.0
  gamma: 0.5288347633542818
  tilt: -0.0004511754534515923
  yaw: -0.0006924936789522501
  l: 0.302
  d0: 0.10200000000000001
  p:
  - 0.10145826782404797
  - 8.085041242375655e-05
  - -9.399410017388466e-05
- a:
  - 1.3508852681944089e-05
  - -5.8457871558112044e-05
  - 2.8649119860239968e-05
  theta: 2.0996310901491784
  gamma: 0.5201081170943102
  tilt: 0.00011200300214440331
  yaw: -0.0006900261170119768
  l: 0.2985
  d0: 0.099
  p:
  - -0.051301814107343344
  - 0.08757051827658589
  - -9.143524466184384e-05
- a:
  - -1.4286881364339467e-05
  - 9.728032965655903e-05
  - -7.589155109726677e-05
  theta: 4.185299546282402
  gamma: 0.5279620987282846
  tilt: 0.0008498736926601925
  yaw: 0.0005942980058650545
  l: 0.301
  d0: 0.1015
  p:
  - -0.050991813099470186
  - -0.0877091303932931
  - 9.391610856483478e-05
description: 'The simulated robot as built: config/simulated_robot.yaml plus machining
  errors beyond the 12 parameters, uniform and seeded: rail points a and platform
  joints p within +-0.1 mm, revolute-axis tilt and yaw within +-0.05 deg. Only driver_sim
  and the demo summary read this file; it never reaches the calibrator.'
