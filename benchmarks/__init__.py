"""Benchmarks of the uavdef_jax simulator (run them from the repository root)."""
