"""Output folders that never lie: heedful writes only into a folder that is new, empty, or holds an
earlier heedful run of the same command (and then only with ``exist_ok``), and it deletes only
what it wrote there.

Every folder heedful writes into gets a manifest (``.heedful.json``: the command and the file
names it may write, as glob patterns). :func:`claim` checks a folder against it before any work:

- a path that is a file, or a folder heedful cannot write to, is refused;
- a folder holding anything the manifest does not cover (or holding anything, with no manifest)
  is refused, naming what is there: heedful never deletes or overwrites files it did not write;
- a folder holding an earlier run is refused unless ``exist_ok``; then the earlier run's files (the
  manifest's patterns, nothing else) are deleted first, so that no output of the earlier run is
  left beside the new one.
"""

from __future__ import annotations

import fnmatch
import json
import os
import shutil
from pathlib import Path

MANIFEST = ".heedful.json"

# what each command may write into its --out folder
OUTPUTS: dict[str, tuple[str, ...]] = {
    "run": (
        "frames.jsonl", "summary.json", "annotated.mp4", "annotated.avi", "error.log",
        ".annotated.partial.*", ".frames.jsonl.*", ".summary.json.*", ".*.tmp",
        # recordings (--mcap, --rerun) written into the run's folder, and their growing partial files
        "*.mcap", "*.rrd", ".*.mcap.partial", ".*.rrd.partial",
    ),
    # several streams in one run (runtime/streams.py): the group's summary; each stream's folder
    # (a "run" folder of its own) is named in the manifest when the group claims the folder
    "streams": ("streams.json", ".streams.json.*", ".*.tmp"),
    "bench": (
        "results.json", "results.md", "curve_*.png", "timeline_*.png", "streams", "live.json", "live.md",
        "error.log", ".results.*", ".*.tmp",
    ),
}  # fmt: skip


class OutputFolderError(ValueError):
    """The output folder cannot be used as it is; the message says why and what to do."""


def _entries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def _covered(name: str, patterns: tuple[str, ...]) -> bool:
    return name == MANIFEST or any(fnmatch.fnmatchcase(name, p) for p in patterns)


def claim(
    out: str | os.PathLike[str],
    command: str,
    exist_ok: bool = False,
    flag: str = "--out",
    dry_run: bool = False,
    extra: tuple[str, ...] = (),
) -> Path:
    """Make ``out`` the output folder of ``command`` (see the module docstring); returns it.
    ``dry_run``: only check (nothing is created or deleted), to refuse a bad folder before any work.
    ``extra``: more names this run writes (the streams' folders of a ``streams`` run); an earlier
    run's own extra names, from its manifest, are its files too."""
    folder = Path(out)
    patterns = OUTPUTS[command] + tuple(extra)
    if folder.exists() and not folder.is_dir():
        raise OutputFolderError(f"{flag} {folder} is a file, not a folder: give a new or empty folder")
    if folder.is_dir():
        names = _entries(folder)
        manifest = _read_manifest(folder)
        if names and manifest is None:
            shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
            raise OutputFolderError(
                f"{flag} {folder} already holds files heedful did not write ({shown}): give a new or "
                "empty folder (heedful never deletes what it did not write)"
            )
        if manifest is not None:
            if manifest.get("command") != command:
                raise OutputFolderError(
                    f"{flag} {folder} holds the output of `heedful {manifest.get('command')}`, not of "
                    f"`heedful {command}`: give another folder"
                )
            earlier_files = tuple(f for f in manifest.get("files", ()) if isinstance(f, str))
            foreign = [n for n in names if not _covered(n, patterns + earlier_files)]
            if foreign:
                raise OutputFolderError(
                    f"{flag} {folder} holds files heedful did not write ({', '.join(foreign[:5])}) beside an "
                    "earlier run: move them, or give a new folder"
                )
            earlier = [n for n in names if n != MANIFEST]
            state, pid = _earlier_run(folder)
            if earlier and state == "running":
                raise OutputFolderError(
                    f"{flag} {folder}: a run is still writing it: process {pid}; give another folder"
                )
            if earlier and dry_run and exist_ok:
                return folder
            if earlier and not exist_ok:
                note = "; that run was killed: its summary still says running" if state == "killed" else ""
                raise OutputFolderError(
                    f"{flag} {folder} holds an earlier `heedful {command}` ({', '.join(earlier[:5])}"
                    f"{note}): pass --exist-ok to replace it, or give a new folder"
                )
            for name in earlier:  # only the manifest's patterns: checked just above
                path = folder / name
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path)
                else:
                    path.unlink()
    if dry_run:
        _check_writable(folder, flag)
        return folder
    try:
        folder.mkdir(parents=True, exist_ok=True)
        from heedful.io.sinks import write_json_atomic

        write_json_atomic(
            folder / MANIFEST, {"written_by": "heedful", "command": command, "files": list(patterns)}
        )
    except OSError as exc:
        raise OutputFolderError(
            f"{flag} {folder} cannot be written to ({exc.strerror or exc}): check the path and its permissions"
        ) from None
    return folder


def add_outputs(folder: str | os.PathLike[str], names: list[str]) -> None:
    """Name more entries of a claimed folder as heedful's (a serve's streams, added while running),
    so that a later run with ``exist_ok`` may replace them."""
    path = Path(folder)
    manifest = _read_manifest(path)
    if manifest is None:
        raise OutputFolderError(f"{path} is not a folder heedful claimed")
    files = [f for f in manifest.get("files", []) if isinstance(f, str)]
    files += [n for n in names if n not in files]
    from heedful.io.sinks import write_json_atomic

    write_json_atomic(path / MANIFEST, {**manifest, "files": files})


def _check_writable(folder: Path, flag: str) -> None:
    """The nearest existing folder on ``folder``'s path must be writable."""
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and (not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK)):
        what = "is not a folder" if not probe.is_dir() else "is not writable"
        raise OutputFolderError(f"{flag} {folder}: {probe} {what}: check the path and its permissions")


def _read_manifest(folder: Path) -> dict | None:
    path = folder / MANIFEST
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("written_by") == "heedful" else None


def _earlier_run(folder: Path) -> tuple[str | None, int | None]:
    """How the earlier run in ``folder`` ended, from its summary: ("running", pid) while its
    process lives, ("killed", None) when its summary still says running and the process is gone,
    (None, None) otherwise (it finished, or left no summary)."""
    try:
        summary = json.loads((folder / "summary.json").read_text())
    except (OSError, ValueError):
        return None, None
    if not isinstance(summary, dict) or summary.get("status") != "running":
        return None, None
    pid = summary.get("pid")
    if isinstance(pid, int) and _alive(pid):
        return "running", pid
    return "killed", None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
