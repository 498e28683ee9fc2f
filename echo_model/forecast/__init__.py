"""The forecaster: ECHO and its peers (networks, losses, training, evaluation, checkpoints, inference)."""
