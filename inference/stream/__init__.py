"""The live pose stream (docs/pose-stream.md): ZeroMQ XPUB publisher, Python client, LSL outlet.

Layer 3: imports only ``inference.geometry`` of the appliance.
"""

from inference.stream.messages import (
    PROTOCOL_VERSION,
    AnimalPose,
    MessageError,
    Pose,
    StreamMeta,
    file_digest,
)
from inference.stream.publisher import PosePublisher, PublisherStatus
from inference.stream.subscriber import PoseSubscriber, SubscriberStatus

__all__ = [
    "PROTOCOL_VERSION",
    "AnimalPose",
    "MessageError",
    "Pose",
    "PosePublisher",
    "PoseSubscriber",
    "PublisherStatus",
    "StreamMeta",
    "SubscriberStatus",
    "file_digest",
]
