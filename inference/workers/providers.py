"""Which ONNX Runtime execution providers a worker uses: the best one installed."""

from __future__ import annotations

from collections.abc import Sequence

PREFERENCE = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


def best_providers(
    requested: str | None = None, available: Sequence[str] | None = None
) -> list[str]:
    """Providers in order of preference among those installed (CPU last, always).

    ``requested`` ("tensorrt", "cuda", "cpu" or a full provider name) forces one; a
    provider that is not installed is a ValueError naming what is.
    """
    if available is None:
        import onnxruntime as ort

        available = ort.get_available_providers()
    available = list(available)
    if requested is not None:
        aliases = {"tensorrt": PREFERENCE[0], "cuda": PREFERENCE[1], "cpu": PREFERENCE[2]}
        name = aliases.get(requested.lower(), requested)
        if name not in available:
            raise ValueError(
                f"ONNX Runtime provider {requested!r} is not installed here; installed: {', '.join(available)}"
            )
        return [name] if name == PREFERENCE[2] else [name, PREFERENCE[2]]
    chosen = [p for p in PREFERENCE if p in available]
    return chosen if PREFERENCE[2] in chosen else [*chosen, PREFERENCE[2]]
