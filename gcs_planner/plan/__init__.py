"""The plan stage: the world a mission describes (`world.py`: height map, free space, checks),
the planning pipeline (`pipeline.py`: guidance -> RRT* -> GA -> smoothing -> verification),
the autopilot mission items and fence a plan becomes (`mission_items.py`) and its exports
(`export.py`: plan JSON, QGC .plan, WPL)."""
