"""Live pose workers: a host's live tap -> crops -> ONNX Runtime -> 2D detections.

:class:`PoseWorker` (``oms pose-worker``), its :class:`WorkerConfig`, the crop planning
of :mod:`.crop_plan` and the foreground locator of :mod:`.foreground`.
"""

from inference.workers.crop_plan import AnimalEstimate, crop_window, estimate_from_pose, plan_crops
from inference.workers.foreground import ForegroundLocator
from inference.workers.providers import best_providers
from inference.workers.worker import PoseWorker, WorkerConfig, WorkerCounters, host_cameras

__all__ = [
    "AnimalEstimate",
    "ForegroundLocator",
    "PoseWorker",
    "WorkerConfig",
    "WorkerCounters",
    "best_providers",
    "crop_window",
    "estimate_from_pose",
    "host_cameras",
    "plan_crops",
]
