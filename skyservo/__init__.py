"""skyservo: command line, run orchestration and MAVLink log tools (metrics, inspect, report)."""
