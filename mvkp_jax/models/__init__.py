"""Flax NNX networks: the descriptor encoder and the pose network."""
