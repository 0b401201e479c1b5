"""PX4 SITL backend: find PX4, run it, bridge its simulator link, fly missions in lockstep (docs/px4.md)."""
