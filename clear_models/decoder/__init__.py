"""The CLEAR decoder (the paper's §3.2 and §3.4): single-step conditional drift in the VAE latent space."""
