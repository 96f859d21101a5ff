from __future__ import annotations

from pathlib import Path

import pytest

from heedful.paths import data_root


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared data folder; tests that need it are skipped with the reason when it is absent."""
    root = data_root()
    if root is None:
        pytest.skip(
            "shared data folder not found: set HEEDFUL_DATA to the folder holding clips/, gt/, models/"
        )
    return root


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Benchmarks run in tests cache their traces and pose crops in a test folder, never in the
    user's cache (``$HEEDFUL_CACHE``, default ``~/.cache/heedful``)."""
    monkeypatch.setenv("HEEDFUL_CACHE", str(tmp_path_factory.mktemp("heedful-cache")))
