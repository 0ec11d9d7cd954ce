"""The run layer: one training run from its typed configuration, with its run directory (and
lock), atomic checkpoints, reporters (history, best network, TensorBoard, progress) and summary.
"""
