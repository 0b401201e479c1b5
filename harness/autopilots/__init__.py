"""Autopilot backends (``embedded/``, ``px4/``) and the MAVSDK client threads both are flown through. Imports the world, never a flight."""
