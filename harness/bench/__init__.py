"""Benchmarks behind ``uavsar bench ...``: one module each, shared timing helpers in ``timing``."""
