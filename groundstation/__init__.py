"""Ground-station runtime: links, mocap, estimator, control loop, REST API, simulator."""

__version__ = "0.1.0"
