"""Dancer train: the command, the loop, checkpoints, the closed-loop parts, the free-run loss and stages, distributed."""
