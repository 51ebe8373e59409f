"""memslam's algorithm layer: the simulated flight and the 4-DoF Rat-SLAM.

Uses :mod:`hwsim` only through its public API.
"""

__version__ = "0.1.0"
