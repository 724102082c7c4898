"""foam_warp benchmark suite: python -m benchmarks.run."""
