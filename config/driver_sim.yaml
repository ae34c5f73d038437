# Parameters of the driver_sim node (prs3_calibration/ros/driver_sim.py), with their defaults.
# Use: driver_sim --ros-args --params-file config/driver_sim.yaml
# Lengths in metres, times in seconds, masses in kg. All are read once at start-up (read-only);
# an invalid value stops the node with exit status 2 and a message naming the parameter.
/**/driver_sim:
  ros__parameters:
    # The simulated robot's TRUE kinematic parameters (only this node reads them) and the plan
    # of releases, run in order. Default: the package's config/simulated_robot.yaml and
    # config/demo_plan.yaml (`ros2 param get /driver_sim plan_file` shows the file used).
    # robot_file: /path/to/simulated_robot.yaml
    # plan_file: /path/to/plan.yaml
    # Run the plan once at start-up, start_delay wall seconds after start (time for the
    # detector to subscribe); otherwise call the run_plan service (std_srvs/Trigger).
    auto_start: false
    start_delay: 1.0
    # ... and, with auto_start, not before this many joint_states subscriptions are matched.
    min_subscribers: 0
    # Encoders: sample and publish rate (Hz), quantisation step (0 = none) and Gaussian noise
    # standard deviation, applied to every joint, locked or not.
    rate_hz: 1000.0
    encoder_resolution: 1.0e-7
    encoder_noise_std: 1.0e-6
    # Names of joints 0, 1, 2 in sensor_msgs/JointState (the detector's joint_names).
    joint_names: [joint_0, joint_1, joint_2]
    # Gravity model (see prs3_calibration/simulator.py): platform mass (three point masses at
    # the spherical joints), released slider mass, viscous damping (N s/m) and Coulomb friction
    # (N) of the released slider. With these defaults a release reaches its fold 0.15-0.9 s
    # after it starts (0.37 s for the nominal robot locked at 0.25 m).
    platform_mass: 5.0
    slider_mass: 0.1
    # Damping at most 1000 N s/m: the integration's work grows with it (a release at 1000
    # takes ~10 s of CPU); a release too stiff to integrate is reported failed, by name.
    damping: 40.0
    coulomb_friction: 0.0
    # How far the joint retracts past its fold before it locks again (m), and the rest before
    # each release and after it (s).
    retract_margin: 1.0e-3
    hold_time: 0.05
    # Peak joint speed of the commanded moves between releases (m/s).
    move_speed: 0.2
    # Simulated seconds per wall second while a plan runs (0 = as fast as max_publish_rate
    # allows); idle holding is published in real time. max_publish_rate caps the messages per
    # wall second whatever time_scale asks. joint_states is reliable and KEEP_ALL: a reader
    # that falls behind fills its queue and the node then waits for it (logged, counted in
    # plan_complete) instead of losing samples, so the stream runs at the slowest reader's
    # pace. The node itself publishes > 30000/s (python -m bench.simulator).
    time_scale: 1.0
    max_publish_rate: 3000.0
    # Encoder noise seed (-1: a fresh seed at every start).
    seed: -1
    # Processes that simulate the next releases while the node publishes (0 = in the node).
    workers: 1
