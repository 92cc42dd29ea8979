"""Neural pressure force in the WCSPH step (thesis 4.4), its fast MLP, and evaluation/benchmarks."""
