"""The trajectory VAE with its maneuver head (the paper's §3.2): its frozen encoder is the space the drift lives in."""
