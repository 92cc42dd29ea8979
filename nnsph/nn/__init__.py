"""Per-cell pressure-force network: model, training loop, model files and cost plots."""
