"""Third-party native log noise kept off the console (``--verbose`` lets it through).

MediaPipe's C++ graphs and the TFLite runtime inside it write to the process's stderr (file
descriptor 2) below Python: ``INFO: Created TensorFlow Lite XNNPACK delegate for CPU``, absl's
``WARNING: All log messages before absl::InitializeLog() ...`` and glog-style ``W0000 ...
inference_feedback_manager.cc:114] ...`` lines, on every run and every new graph, whatever
``GLOG_minloglevel`` says. :class:`NativeLogFilter` puts a pipe in front of descriptor 2 and a
thread that forwards every line except those informational and warning ones; errors (``E``/``F``
lines), Python's own messages and tracebacks pass unchanged.
"""

from __future__ import annotations

import os
import re
import sys
import threading
from types import TracebackType

# glog/absl INFO and WARNING lines (I1218 ..., W0000 00:00:17976... 123 file.cc:45] ...), TFLite's
# delegate notice and absl's pre-initialisation notice
NOISE = re.compile(
    rb"^(?:[IW]\d{4} [\d:.]+\s+\d+ [\w./-]+:\d+\] |INFO: Created TensorFlow Lite |"
    rb"WARNING: All log messages before absl::InitializeLog\(\) is called)"
)
# the same, glued after a progress bar's text on its line (the bar redraws with "\r", no newline)
NOISE_GLUED = re.compile(rb"(?<=[\]|\r])" + NOISE.pattern.removeprefix(b"^"))


class NativeLogFilter:
    """A context manager: while open, lines written to descriptor 2 that match :data:`NOISE` are
    dropped and the rest forwarded to the original stderr."""

    def __init__(self) -> None:
        self._saved: int | None = None
        self._thread: threading.Thread | None = None
        self.dropped = 0

    def __enter__(self) -> NativeLogFilter:
        try:
            sys.stderr.flush()
            saved = os.dup(2)
        except (OSError, ValueError):  # no descriptor 2 (an embedded interpreter): nothing to filter
            return self
        read, write = os.pipe()
        os.dup2(write, 2)
        os.close(write)
        self._saved = saved
        self._thread = threading.Thread(target=self._pump, args=(read, saved), daemon=True)
        self._thread.start()
        return self

    def _pump(self, read: int, out: int) -> None:
        pending = b""
        try:
            while chunk := os.read(read, 65536):
                pending += chunk
                *lines, pending = pending.split(b"\n")
                for line in lines:
                    self._emit(line + b"\n", out)
            if pending:
                self._emit(pending, out)
        finally:
            os.close(read)

    def _emit(self, line: bytes, out: int) -> None:
        if NOISE.match(line):
            self.dropped += 1
            return
        # a progress bar redraws its line ("\r" first, no newline): a native line printed
        # meanwhile is glued to the bar's text; it is cut off there and the bar's text kept
        glued = NOISE_GLUED.search(line)
        if glued is not None:
            self.dropped += 1
            line = line[: glued.start()]
        self._write(line, out)

    def _write(self, line: bytes, out: int) -> None:
        if not line:
            return
        try:
            os.write(out, line)
        except OSError:  # the original stderr is gone (closed after a writer outlived the filter)
            pass

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._saved is None:
            return
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os.dup2(self._saved, 2)  # the pipe's last writer closes: the pump reads to its end
        if self._thread is not None:
            self._thread.join(5.0)
        os.close(self._saved)
        self._saved = None
