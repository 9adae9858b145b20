"""Studies: the paper's simulations (reproduce) and benchmarks against peers (bench)."""
