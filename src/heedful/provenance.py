"""What produced a run's numbers: ``summary.json``'s ``provenance`` (heedful's version, the
resolved configuration, each module's backend and model files with their SHA-256, and the
versions of the libraries that ran them)."""

from __future__ import annotations

import dataclasses
import hashlib
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

from heedful import __version__

# the distributions whose versions the numbers depend on (those installed are recorded)
LIBRARIES = (
    "numpy",
    "scipy",
    "onnxruntime",
    "onnxruntime-gpu",
    "mediapipe",
    "opencv-contrib-python",
    "protobuf",
    "ultralytics",
    "torch",
    "supervision",
)


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def library_versions() -> dict[str, str]:
    out = {}
    for name in LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def module_provenance(module: Any) -> dict[str, Any]:
    """A module's backend and its model files (path, SHA-256; a file gone since it was loaded is
    recorded as missing)."""
    files = {}
    for path in getattr(module, "model_files", ()):
        path = Path(path)
        files[str(path)] = file_sha256(path) if path.is_file() else "missing"
    return {"backend": module.backend, "files": files}


def provenance(pipeline: Any) -> dict[str, Any]:
    """The run's provenance: heedful's version, Python and the platform, the libraries, each
    module and the configuration the loop ran with (every parameter, resolved)."""
    modules = {name: module_provenance(stage.module) for name, stage in pipeline.stages.items()}
    return {
        "heedful": __version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "libraries": library_versions(),
        "modules": modules,
        "config": dataclasses.asdict(pipeline.config),
    }
