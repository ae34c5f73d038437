# Parameters of the detector node (prs3_calibration/ros/detector.py), with their defaults.
# Use: detector --ros-args --params-file config/detector.yaml
# Lengths in metres, times in seconds. All are read once at start-up (read-only).
/**/detector:
  ros__parameters:
    # Names of joints 0, 1, 2 in sensor_msgs/JointState (any order in the message; other joints
    # are ignored; a message missing one of them is dropped).
    joint_names: [joint_0, joint_1, joint_2]
    # Output topic for prs3_calibration_msgs/SingularReading (relative: namespaces apply).
    output_topic: singular_readings
    # single_threaded (rclpy's default, sustains ~3 kHz here) or events (rclpy's experimental
    # events executor in Jazzy, ~4x less CPU per message: for streams much faster than 1 kHz).
    executor: single_threaded
    # A joint within this distance of its rest value counts as locked (well above the noise).
    lock_tolerance: 2.0e-5
    # Smallest rise of the released joint from rest to its peak (> lock_tolerance).
    min_rise: 1.0e-3
    # Peak fit: polynomial of fit_degree over the samples within fit_drop of the peak, at most
    # fit_window wide, widened to min_fit_samples but never below max_fit_drop from the peak
    # (keep max_fit_drop under the driver's retraction before it stops the joint); rejected
    # above max_fit_rms.
    fit_drop: 2.0e-4
    max_fit_drop: 5.0e-4
    fit_window: 0.2
    fit_degree: 4
    min_fit_samples: 9
    max_fit_rms: 5.0e-6
    # All joints still (within lock_tolerance / 2) for rest_time before a release counts; a
    # release with no new maximum and no retraction for stall_time, or longer than
    # max_release_time, is abandoned.
    rest_time: 0.02
    stall_time: 0.25
    max_release_time: 20.0
    # A gap between stamps longer than this abandons a release in progress.
    max_gap: 0.05
    # Samples kept for the fit (ring buffer).
    buffer_size: 2048
    # Stamps that jump back by more than this start a new stream (a restarted driver): the
    # detector resets and says so, instead of dropping the new stream as out of order.
    restart_interval: 1.0
