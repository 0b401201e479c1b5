"""Example QGroundControl plans and their generator (`python -m missions.plans.generate`)."""
