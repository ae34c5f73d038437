"""Self-calibration of 3-PRS parallel manipulators through direct kinematic singularities.

The core (everything but :mod:`prs3_calibration.nodes`) is pure numpy/scipy and never imports
rclpy.
"""

__version__ = '0.1.0'
