"""Training: optimisers by name, pure train steps, loops, Orbax checkpoints, metric writers."""
