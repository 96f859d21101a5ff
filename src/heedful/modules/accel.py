"""Which accelerator a module runs on: ``--device cpu | cuda[:N] | tensorrt[:N] | openvino``.

ONNX models run on onnxruntime's execution providers: the requested one first, with the CPU
behind it for the operators it lacks. A provider this onnxruntime does not have is not an error:
the module runs on the CPU and :func:`onnx_providers` says what is missing (``heedful run``
prints it in its one-line note of the modules used). MediaPipe's Python solutions run on the CPU
whatever is asked; ultralytics takes the device itself (``cpu``, ``cuda:N``).
"""

from __future__ import annotations

from typing import Any

KINDS = ("cpu", "cuda", "tensorrt", "openvino")
_PROVIDER = {
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
}
_PACKAGE = {
    "cuda": "onnxruntime-gpu",
    "tensorrt": "onnxruntime-gpu (and TensorRT)",
    "openvino": "onnxruntime-openvino",
}
DEVICE_HELP = (
    "the accelerator: cpu | cuda[:N] | tensorrt[:N] | openvino (ONNX models; MediaPipe runs on the CPU)"
)


def parse_device(text: str) -> tuple[str, int]:
    """``cpu``, ``cuda``, ``cuda:1``, ``tensorrt:0``, ``openvino`` -> (kind, index); ValueError
    naming the valid values otherwise (and the new flag, for the old scheduling values)."""
    value = str(text).strip().lower()
    if value in ("shared", "separate"):
        raise ValueError(
            f"--device now selects the accelerator ({', '.join(KINDS)}[:N]); the scheduling device "
            f"model is --device-model {value}"
        )
    kind, sep, index = value.partition(":")
    if kind not in KINDS or (sep and not index.isdigit()) or (sep and kind in ("cpu", "openvino")):
        raise ValueError(f"unknown device {text!r}: use cpu, cuda, cuda:N, tensorrt, tensorrt:N or openvino")
    return kind, int(index or 0)


def onnx_providers(device: str, available: list[str] | None = None) -> tuple[list[Any], str, str]:
    """onnxruntime providers for ``device``: (providers, the device actually used, a note: empty,
    or what is missing and that the CPU is used instead). ``available``: onnxruntime's
    ``get_available_providers()`` (asked when not given)."""
    kind, index = parse_device(device)
    import onnxruntime as ort

    # every ONNX session heedful opens comes through here: onnxruntime's telemetry events (the
    # interpreter's path, the CPU model, a device id) are turned off first
    ort.disable_telemetry_events()
    if kind == "cpu":
        return ["CPUExecutionProvider"], "cpu", ""
    if available is None:
        available = list(ort.get_available_providers())
    wanted = _PROVIDER[kind]
    if wanted not in available:
        note = (
            f"{device} requested but this onnxruntime has no {wanted} (it has {', '.join(available)}; "
            f"install {_PACKAGE[kind]}): running on the CPU"
        )
        return ["CPUExecutionProvider"], "cpu", note
    options = {} if kind == "openvino" else {"device_id": index}
    chain: list[Any] = [(wanted, options)]
    if kind == "tensorrt" and "CUDAExecutionProvider" in available:
        chain.append(("CUDAExecutionProvider", {"device_id": index}))
    chain.append("CPUExecutionProvider")
    used = kind if kind == "openvino" else f"{kind}:{index}"
    return chain, used, ""
