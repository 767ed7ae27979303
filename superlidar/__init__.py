"""SuperLiDAR: dense, calibrated intensity images from a Livox MID-360, and what they enable.

This package is the sensor core (io, projection, fusion, odometry, intensity physics, viz) with
the simulator in ``superlidar.sim`` above it; ``superlidar.cli`` is the command layer on top of
everything. Imports point down only: superlidar.cli > evaluation > apps.lanes | apps.loop_closure
> densifier > superlidar.sim > superlidar (``tests/test_layers.py`` checks it).
"""
