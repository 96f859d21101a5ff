"""The loop depends on the policies and the stages, never the other way round (issue 18: the
pipeline/policy import cycle removed): no module the pipeline imports names heedful.pipeline, not
even for type checking (they read the loop through heedful.context.Loop)."""

from __future__ import annotations

import ast
from pathlib import Path

import heedful

PACKAGE = Path(heedful.__file__).resolve().parent


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


def _path(module: str) -> Path | None:
    rel = Path(*module.split(".")[1:])
    for candidate in (PACKAGE / rel.with_suffix(".py"), PACKAGE / rel / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def test_nothing_the_pipeline_imports_imports_it_back() -> None:
    direct = {m for m in _imports(PACKAGE / "pipeline.py") if m.startswith("heedful.")}
    assert {"heedful.policy", "heedful.stages.base", "heedful.context"} <= direct
    for module in sorted(direct):
        path = _path(module)
        assert path is not None, module
        assert "heedful.pipeline" not in _imports(path), f"{module} imports heedful.pipeline"
    for path in [
        *(PACKAGE / "stages").glob("*.py"),
        PACKAGE / "bench" / "policies.py",
        PACKAGE / "bench" / "oracle.py",
    ]:
        assert "heedful.pipeline" not in _imports(path), path
