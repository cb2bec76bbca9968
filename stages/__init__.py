"""Thin Hydra entry points, one per pipeline stage (``python -m stages.<name>``)."""
