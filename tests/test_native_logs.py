"""Native log noise off the console: what the filter drops and what it lets through."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from heedful.native_logs import NativeLogFilter

REPO = Path(__file__).resolve().parents[1]
NOISE = [
    b"INFO: Created TensorFlow Lite XNNPACK delegate for CPU.\n",
    b"WARNING: All log messages before absl::InitializeLog() is called are written to STDERR\n",
    b"W0000 00:00:1797617847.357805   17197 inference_feedback_manager.cc:114] Feedback manager ...\n",
    b"I1218 10:11:12.123456   42 gl_context.cc:369] GL version: 3.2\n",
]
KEPT = [
    b"E0000 00:00:1797617847.357805   17197 calculator_graph.cc:887] INTERNAL: graph failed\n",
    b"heedful: bad configuration: unknown field x\n",
    b"Traceback (most recent call last):\n",
    b"a last line without a newline",
]


def test_the_filter_drops_info_and_warning_lines_and_keeps_the_rest(capfd: pytest.CaptureFixture) -> None:
    with NativeLogFilter() as logs:
        for line in [NOISE[0], KEPT[0], NOISE[1], KEPT[1], NOISE[2], NOISE[3], KEPT[2], KEPT[3]]:
            os.write(2, line)
        print("from python", file=sys.stderr, flush=True)
    err = capfd.readouterr().err.encode()
    assert logs.dropped == len(NOISE)
    for line in NOISE:
        assert line.strip() not in err
    for line in KEPT:
        assert line.strip() in err
    assert b"from python" in err
    # a native line printed while a progress bar redraws its line (carriage returns, no newline):
    # the bar's text is kept, the native line dropped
    with NativeLogFilter() as logs:
        os.write(2, b"\rbikes:  5%|5         | 65/1394 [00:01<00:21, 60.68frame/s]" + NOISE[2])
        os.write(2, b"\rbikes:  6%|6         | 72/1394\r" + NOISE[3])
        os.write(2, b"\rbikes:  7%|7         | 80/1394\n")
        os.write(2, b"a user's line naming W0000 00:00:1.0 1 f.cc:1] stays\n")
    err = capfd.readouterr().err.encode()
    assert logs.dropped == 2 and b"inference_feedback_manager" not in err and b"gl_context" not in err
    assert b"naming W0000 00:00:1.0 1 f.cc:1] stays" in err
    assert b"65/1394" in err and b"72/1394" in err and b"80/1394" in err
    os.write(2, NOISE[0])  # closed: descriptor 2 is the original again
    assert NOISE[0].strip() in capfd.readouterr().err.encode()


@pytest.mark.slow
def test_heedful_run_is_quiet_unless_verbose(shared_data: Path, tmp_path: Path) -> None:
    clip = REPO / "data" / "bikes.mp4"
    if not clip.exists():
        clip = shared_data / "clips" / "street-cuts.mp4"
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    errs = {}
    for flag in ([], ["--verbose"]):
        args = ["run", "--source", str(clip), "--out", str(tmp_path / str(len(flag))), "--quiet"]
        args += ["--max-frames", "40", *flag]
        done = subprocess.run(
            [sys.executable, "-c", "import sys; from heedful.cli import main; sys.exit(main())", *args],
            capture_output=True, text=True, env=env,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        errs[bool(flag)] = done.stderr
    assert "XNNPACK" not in errs[False] and "W0000" not in errs[False]
    assert "XNNPACK" in errs[True]  # the noise is MediaPipe's, really there without the filter
