"""After the flight (and beside the plan): the metrics and report files (`metrics.py`) and the
figures (`plots/`)."""
