"""Training data from few annotations (issue 17): keyframes, view proposals, annotation
import, geometric verification, cross-view propagation, augmentation, training sets.

Each step is a function here and an ``oms dataset STEP`` verb; formats in docs/dataset.md.
Layer 3: uses inference.geometry and inference.model, never acquisition.
"""
