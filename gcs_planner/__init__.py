"""gcs-planner: plan UAV paths through a city from a top-view image and fly them over MAVLink."""

__version__ = "0.1.0"
