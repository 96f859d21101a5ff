"""External relevance: another system (e.g. an LLM-based relevance service) sets relevance per track or
per class, asynchronously (docs/relevance.md).

:class:`ExternalRelevance` is a thread-safe store: any thread calls :meth:`~ExternalRelevance.set_track`,
:meth:`~ExternalRelevance.set_class` or :meth:`~ExternalRelevance.submit`; the relevance model polls it
once per frame (:meth:`~ExternalRelevance.poll`), so an update is applied on the next frame. An update
with a stream time ``t`` waits until the stream reaches ``t``; among the updates of one key that apply,
the latest submitted wins. ``relevance: null`` removes the key's value. By default a value replaces the
objective's prior of that track or class (the scene evidence still moves it); ``"fixed": true`` makes
it the output itself. ``{"objective": "reading"}`` changes the task (an objective-change event).

:class:`JsonlRelevanceReader` tails a JSON-lines file (``heedful run --relevance-in``), one update a line::

    {"t": 1.2, "track_id": 3, "relevance": 0.9}
    {"class": "cup", "relevance": 0.8, "fixed": true}
    {"t": 5.0, "objective": "reading"}
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from heedful.scene.objectives import PROFILES, Objective, resolve_objective

OBJECTIVE_SUFFIXES = (".json", ".yaml", ".yml", ".toml")


@dataclass(frozen=True)
class ExternalValue:
    """One external update: ``relevance`` (None removes), from stream time ``t`` (None: next frame)."""

    relevance: float | None
    t: float | None = None
    fixed: bool = False
    seq: int = 0


Key = tuple[str, Any]  # ("track", id) or ("class", name)


def _value(relevance: Any) -> float | None:
    if relevance is None:
        return None
    if isinstance(relevance, bool) or not isinstance(relevance, int | float) or not 0 <= relevance <= 1:
        raise ValueError(f"relevance must be a number in [0, 1] or null, got {relevance!r}")
    return float(relevance)


class ExternalRelevance:
    """Thread-safe store of external relevance per track id and per class name. An objective
    change is resolved where it is submitted (the feed reader's thread, never the frame loop's);
    an objective *file* is accepted only from ``objectives_dir`` (None: none; profiles and
    sentences always)."""

    def __init__(self, objectives_dir: str | Path | None = None) -> None:
        self.objectives_dir = None if objectives_dir is None else Path(objectives_dir).resolve()
        self._lock = threading.Lock()
        self._pending: list[tuple[Key, ExternalValue]] = []
        self._tracks: dict[int, ExternalValue] = {}
        self._classes: dict[str, ExternalValue] = {}
        self._objectives: list[tuple[float | None, Objective]] = []
        self._seq = 0

    def _put(self, key: Key, relevance: Any, t: float | None, fixed: bool) -> None:
        value = _value(relevance)
        with self._lock:
            self._seq += 1
            self._pending.append(
                (key, ExternalValue(value, None if t is None else float(t), bool(fixed), self._seq))
            )

    def set_track(
        self, track_id: int, relevance: float | None, t: float | None = None, fixed: bool = False
    ) -> None:
        self._put(("track", int(track_id)), relevance, t, fixed)

    def set_class(
        self, class_name: str, relevance: float | None, t: float | None = None, fixed: bool = False
    ) -> None:
        self._put(("class", str(class_name)), relevance, t, fixed)

    def set_objective(self, objective: str, t: float | None = None) -> None:
        """Change the task (a profile name, a sentence, or an objective file in ``objectives_dir``)
        from stream time ``t``; resolved here, so a bad one is refused to the caller."""
        spec = str(objective).strip()
        path = Path(spec)
        if spec.lower() not in PROFILES and (path.suffix in OBJECTIVE_SUFFIXES or path.exists()):
            inside = self.objectives_dir is not None and path.resolve().is_relative_to(self.objectives_dir)
            if not inside or not path.resolve().is_file():
                where = (
                    f"in {self.objectives_dir}"
                    if self.objectives_dir
                    else "in a folder given by --objectives-dir"
                )
                raise ValueError(
                    f"an objective file from the relevance feed must be a file {where}; got {spec[:200]!r}"
                )
        resolved = resolve_objective(spec)
        with self._lock:
            self._objectives.append((None if t is None else float(t), resolved))

    def poll_objective(self, now: float) -> Objective | None:
        """The latest objective submitted that is due at ``now`` (None when there is none)."""
        with self._lock:
            due = [o for t, o in self._objectives if t is None or t <= now]
            self._objectives = [(t, o) for t, o in self._objectives if not (t is None or t <= now)]
            return due[-1] if due else None

    def submit(self, update: dict[str, Any]) -> None:
        """One update as data: ``{"track_id": 3 | "class": "cup", "relevance": p | null, "t"?, "fixed"?}``
        or ``{"objective": "reading", "t"?}``."""
        if not isinstance(update, dict):
            raise ValueError(f"an external relevance update must be an object, got {update!r}")
        if sum(k in update for k in ("track_id", "class", "objective")) != 1:
            raise ValueError(f"give exactly one of track_id, class or objective: {update!r}")
        t = update.get("t")
        if t is not None and (isinstance(t, bool) or not isinstance(t, int | float)):
            raise ValueError(f"t must be a number of seconds, got {t!r}")
        if "objective" in update:
            self.set_objective(str(update["objective"]), t)
            return
        if "relevance" not in update:
            raise ValueError(f"no relevance in {update!r}")
        fixed = bool(update.get("fixed", False))
        if "track_id" in update:
            tid = update["track_id"]
            if isinstance(tid, bool) or not isinstance(tid, int):
                raise ValueError(f"track_id must be an integer, got {tid!r}")
            self.set_track(tid, update["relevance"], t, fixed)
        else:
            self.set_class(str(update["class"]), update["relevance"], t, fixed)

    def poll(self, now: float) -> tuple[dict[int, ExternalValue], dict[str, ExternalValue]]:
        """Apply the pending updates due at stream time ``now``; the current values per track and class."""
        with self._lock:
            due = [(k, v) for k, v in self._pending if v.t is None or v.t <= now]
            if due:
                self._pending = [(k, v) for k, v in self._pending if not (v.t is None or v.t <= now)]
            for (kind, name), value in sorted(due, key=lambda kv: kv[1].seq):  # latest submitted wins
                table: dict[Any, ExternalValue] = self._tracks if kind == "track" else self._classes  # type: ignore[assignment]
                if value.relevance is None:
                    table.pop(name, None)
                else:
                    table[name] = value
            return dict(self._tracks), dict(self._classes)

    def __len__(self) -> int:
        with self._lock:
            return len(self._pending) + len(self._tracks) + len(self._classes) + len(self._objectives)


class JsonlRelevanceReader:
    """Feeds ``store`` from a JSON-lines file that another process appends to.

    :meth:`read_available` reads the complete lines written since the last call, without blocking (a
    partial last line waits for its newline); :meth:`start` runs it every ``poll_s`` on a daemon thread
    until :meth:`stop`. The file may not exist yet; a truncated file is read again from its start.
    Bad lines are skipped and kept in :attr:`errors`."""

    def __init__(self, path: str | Path, store: ExternalRelevance, poll_s: float = 0.05) -> None:
        self.path = Path(path)
        self.store = store
        self.poll_s = poll_s
        self.errors: list[str] = []
        self.lines = 0
        self._fh: BinaryIO | None = None
        self._buf = b""
        self._pos = 0  # bytes consumed, kept across stop() / a reopened file
        self._lineno = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def read_available(self) -> int:
        """Submit every complete new line; returns how many updates were accepted."""
        with self._lock:
            if self._fh is None:
                try:
                    self._fh = self.path.open("rb")
                except FileNotFoundError:
                    return 0
                self._fh.seek(self._pos)
            try:
                if self.path.stat().st_size < self._pos:  # truncated: start over
                    self._fh.seek(0)
                    self._buf, self._lineno, self._pos = b"", 0, 0
            except FileNotFoundError:
                return 0
            chunk = self._fh.read()
            self._pos += len(chunk)
            self._buf += chunk
            *lines, self._buf = self._buf.split(b"\n")
            accepted = 0
            for raw in lines:
                self._lineno += 1
                text = raw.decode("utf-8", "replace").strip()
                if not text:
                    continue
                try:
                    self.store.submit(json.loads(text))
                    accepted += 1
                except (ValueError, ImportError) as exc:  # json.JSONDecodeError is a ValueError
                    self.errors.append(f"{self.path}:{self._lineno}: {str(exc)[:300]}")
                    del self.errors[:-100]  # the last 100: a hostile feed cannot fill the memory
            self.lines += accepted
            return accepted

    def _run(self) -> None:
        while not self._stop.is_set():
            self.read_available()
            self._stop.wait(self.poll_s)

    def start(self) -> JsonlRelevanceReader:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="heedful-relevance-in", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._lock:
            if self._fh is not None:
                self._fh.close()
                self._fh = None

    def __enter__(self) -> JsonlRelevanceReader:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
