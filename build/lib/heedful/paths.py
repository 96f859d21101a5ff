"""Where heedful finds the shared data (clips, labels) and the COCO detector models.

The data root is ``$HEEDFUL_DATA`` when set, else ``../shared/data`` relative to the working
directory or to the repository checkout. Models live in ``$HEEDFUL_MODELS`` when set, else in
``<data root>/models``. Nothing is ever copied into the repository.
"""

from __future__ import annotations

import os
from pathlib import Path

_REPO_ROOT = Path(__file__).resolve().parents[2]


def data_root() -> Path | None:
    """The shared data folder, or None when it is absent."""
    env = os.environ.get("HEEDFUL_DATA")
    if env:
        path = Path(env).expanduser()
        return path if path.is_dir() else None
    for base in (Path.cwd(), _REPO_ROOT):
        path = (base / ".." / "shared" / "data").resolve()
        if path.is_dir():
            return path
    return None


def models_dir() -> Path | None:
    """The folder holding the COCO detector ONNX models, or None when it is absent."""
    env = os.environ.get("HEEDFUL_MODELS")
    if env:
        path = Path(env).expanduser()
        return path if path.is_dir() else None
    root = data_root()
    if root is not None and (root / "models").is_dir():
        return root / "models"
    return None
