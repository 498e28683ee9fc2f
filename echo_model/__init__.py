"""ECHO: social motion forecasting and the shared human-robot latent space (no zenoh here)."""
