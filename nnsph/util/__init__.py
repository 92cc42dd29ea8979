"""Small utilities shared across the pipeline stages (timers)."""
