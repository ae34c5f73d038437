# Parameters of the calibrator node (prs3_calibration/ros/calibrator.py), with their defaults.
# Use: calibrator --ros-args --params-file config/calibrator.yaml
# Lengths in metres. A bad value stops the node at start-up with a message naming the
# parameter. The files and position_limits are read once at start-up (read-only); noise_std,
# min_readings, max_iterations, fixed_parameters, reference_file and model can also be set
# while the node runs (`ros2 param set /calibrator noise_std 1.0e-6`; checked as at start-up,
# refused while a calibration runs).
/**/calibrator:
  ros__parameters:
    # Initial (nominal) parameters; default: the installed config/nominal_robot.yaml.
    # nominal_file: /path/to/nominal_robot.yaml
    # Accepted singular readings, one JSON object per line, fsync'd; reloaded on start.
    # Default: $ROS_HOME/prs3_calibration/readings.jsonl (ROS_HOME defaults to ~/.ros).
    # dataset_file: /path/to/readings.jsonl
    # Calibrated parameters with std devs and fit figures, written after each success ('' for
    # none). Default: $ROS_HOME/prs3_calibration/calibrated_robot.yaml.
    # output_file: /path/to/calibrated_robot.yaml
    # Encoder noise standard deviation (>= 0). 0: unknown, the covariance is then scaled by
    # the fit's reduced chi-square; > 0 also weights for noisy locked readings.
    noise_std: 0.0
    # Fewest readings a calibration runs on (>= 1; the fit needs at least one per free
    # parameter, priors and height references included).
    min_readings: 12
    # Levenberg-Marquardt iterations allowed per calibration (>= 1).
    max_iterations: 100
    # Parameters held at their current values when a calibrate request names none, from
    # alpha beta r_p l1 l2 l3 gamma1 gamma2 gamma3 d01 d02 d03 (default: none), e.g. [d01].
    fixed_parameters: []
    # Absolute references (YAML for prs3_calibration.core.calibration.load_references: `priors:`
    # e.g. a homing d01, `heights:` platform heights at encoder triples); '' for none.
    reference_file: ''
    # Plausible range [low, high] of every encoder reading; readings outside are rejected.
    position_limits: [-1.0, 1.0]
    # Kinematic model fitted: '12' (the 12-parameter model), 'extended' or 'auto'.
    model: '12'
    # After a restart, start from output_file when it records a successful calibration (the
    # log says so); false: start from nominal_file.
    resume: true
    # Rate (Hz, > 0, <= 100) at which calibration/progress repeats the latest report while no
    # calibration runs (the topic is also latched: transient local).
    progress_rate_hz: 1.0
