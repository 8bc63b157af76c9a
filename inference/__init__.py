"""Pose inference: geometry and triangulation, the CPM model, live pose, training data, behaviour."""
