"""Training of the map denoiser: data generation from Warp simulations, dataset, training, evaluation."""
