"""GenICam driver layer: one camera protocol, several backends (harvesters, Aravis, simulated).

Everything needed to open a camera and grab a frame, in one import::

    from acquisition.cameras import CameraSettings, TriggerMode, create_backend

    backend = create_backend("sim")  # or "aravis", "harvesters" (cti_paths=[...])
    camera = backend.open("SIM-0001")
    camera.configure(CameraSettings(trigger_mode=TriggerMode.OFF))
    camera.start()
    with camera.fetch(timeout_s=2.0) as frame:
        image = frame.pixels.copy()  # pixels are valid only inside the with block
    camera.close()
    backend.close()

Backends are created by name and imported only then: a host without Aravis or
harvesters can still use the rest.
"""

from acquisition.cameras.lifecycle import CameraState, CameraStateError
from acquisition.cameras.protocol import (
    Camera,
    CameraBackend,
    CameraError,
    CameraHealth,
    CameraNotFound,
    CameraSettings,
    ConfigurationRefused,
    DeviceInfo,
    DeviceLost,
    FetchTimeout,
    Frame,
    FrameReleased,
    FrameStatus,
    IncompleteFrame,
    PixelFormat,
    PreflightReport,
    TriggerActivation,
    TriggerMode,
    TriggerSource,
)
from acquisition.cameras.registry import (
    BackendUnavailable,
    backend_names,
    create_backend,
    register_backend,
    unavailable_reason,
)

__all__ = [
    "BackendUnavailable",
    "Camera",
    "CameraBackend",
    "CameraError",
    "CameraHealth",
    "CameraNotFound",
    "CameraSettings",
    "CameraState",
    "CameraStateError",
    "ConfigurationRefused",
    "DeviceInfo",
    "DeviceLost",
    "FetchTimeout",
    "Frame",
    "FrameReleased",
    "FrameStatus",
    "IncompleteFrame",
    "PixelFormat",
    "PreflightReport",
    "TriggerActivation",
    "TriggerMode",
    "TriggerSource",
    "backend_names",
    "create_backend",
    "register_backend",
    "unavailable_reason",
]
