"""--device: the accelerator, onnxruntime's providers and the fallback to the CPU."""

from __future__ import annotations

from pathlib import Path

import pytest

from heedful.modules.accel import onnx_providers, parse_device

ALL = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]


def test_device_names() -> None:
    assert parse_device("cpu") == ("cpu", 0)
    assert parse_device("CUDA") == ("cuda", 0) and parse_device("cuda:1") == ("cuda", 1)
    assert parse_device("tensorrt:2") == ("tensorrt", 2) and parse_device("openvino") == ("openvino", 0)
    for bad in ("gpu", "cuda:x", "cpu:1", "cuda:", "mps"):
        with pytest.raises(ValueError, match="unknown device"):
            parse_device(bad)
    for old in ("shared", "separate"):  # the old meaning of --device, refused with the new flag
        with pytest.raises(ValueError, match=f"--device-model {old}"):
            parse_device(old)


def test_providers_follow_the_device_with_the_cpu_behind() -> None:
    assert onnx_providers("cpu", ALL) == (["CPUExecutionProvider"], "cpu", "")
    chain, used, note = onnx_providers("cuda:1", ALL)
    assert chain == [("CUDAExecutionProvider", {"device_id": 1}), "CPUExecutionProvider"]
    assert used == "cuda:1" and note == ""
    chain, used, _ = onnx_providers("tensorrt", ALL)
    assert [c[0] if isinstance(c, tuple) else c for c in chain] == ALL and used == "tensorrt:0"


def test_a_missing_provider_falls_back_to_the_cpu_and_says_what_is_missing() -> None:
    chain, used, note = onnx_providers("cuda", ["CPUExecutionProvider"])
    assert chain == ["CPUExecutionProvider"] and used == "cpu"
    assert "CUDAExecutionProvider" in note and "onnxruntime-gpu" in note and "CPU" in note


@pytest.mark.slow
def test_the_onnx_detector_on_a_missing_accelerator_runs_on_the_cpu(shared_data: Path) -> None:
    import numpy as np
    import onnxruntime as ort

    from heedful.modules.registry import build_detector
    from heedful.types import Frame

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime has CUDA: the fallback is not exercised here")
    det = build_detector("yolox", shared_data / "models", device="cuda")
    assert det.device == "cpu" and "CUDAExecutionProvider" in det.device_note
    assert det.session.get_providers() == ["CPUExecutionProvider"]  # type: ignore[attr-defined]
    det(Frame(0, 0.0, np.zeros((240, 320, 3), np.uint8)))  # and it runs
