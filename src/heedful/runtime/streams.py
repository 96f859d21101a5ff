"""Several live streams in one process, on one device (docs/scale.md): ``heedful run --source A
--source B ...``.

Each stream has its own pipeline (tracker, estimates, policy), source, live runtime and output
folder (``--out/<stream>/``, as a single run writes it); the modules' runs of every stream share
the device model (``shared``: one lock that every runner's workers take in turn; ``separate``:
each module's worker on its own). With a device budget (``--budget``), who gets device time is
the arbiter (:func:`arbitrate`):

- ``shared`` (the default): one price on device time for every stream and module
  (:class:`~heedful.scheduler.SharedBudget` on the wall clock, toward the total budget), so the
  runs chosen, whichever stream they are on, are those whose expected accuracy per device-ms
  beats the same price; each stream's age triggers are priced as under a device budget, and
  ``Config.max_overdue`` floors them per stream;
- ``independent``: each stream its own controller at an equal share of the total.

On the CPU, each stream's models get the cores its loops leave (:func:`model_threads`): on this
2-core machine with 4 streams, an ONNX detector on 2 threads took both cores whenever it ran and
every loop waited for it (docs/live_streams.md).

Each stream runs in its own thread; Ctrl-C (or SIGTERM) stops every stream, each writing its
summary as a single run does; a stream that fails is reported in ``streams.json`` while the others
go on.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from heedful.io.frame_source import FrameSource
from heedful.io.sinks import write_json_atomic
from heedful.pipeline import Pipeline
from heedful.policy import HeedfulPolicy
from heedful.runtime.offline import run_source
from heedful.scheduler import BudgetController, SharedBudget

ARBITERS = ("shared", "independent")


def model_threads(streams: int, device: str = "cpu", cpus: int | None = None) -> int | None:
    """The intra-op CPU threads each ONNX model of ``streams`` streams in one process gets on
    ``device``: the cores left once every stream's loop has one, at least 1; None (the modules'
    own, 2) for one stream, on an accelerator, or where at least 2 cores are left. The loop's
    step is the stream's latency, and a model run on the CPU holding every core delays every
    loop by its whole length: 4 streams on 2 cores, detector on 2 threads against 1 (the same
    runs), worst p95 over alone 2.09 and 2.33 against 1.33 and 1.62."""
    if streams < 2 or device != "cpu":
        return None
    left = (cpus or os.cpu_count() or 1) - streams
    return None if left >= 2 else max(left, 1)


@dataclass
class Stream:
    """One stream of a group: its folder name, loop, source and output folder."""

    name: str
    pipeline: Pipeline
    source: FrameSource
    out: Path


def stream_names(specs: list[str]) -> list[str]:
    """A folder name per source, unique within the group: a file's stem, ``camera<N>`` for a camera
    index, a URL's last path part; a name taken already gets ``-2``, ``-3``, ..."""
    names: list[str] = []
    for spec in specs:
        text = str(spec)
        if text.isdigit():
            base = f"camera{text}"
        else:
            base = Path(text.split("?")[0].rstrip("/")).stem or "stream"
        base = re.sub(r"[^A-Za-z0-9_.-]+", "_", base).strip("._") or "stream"
        name, k = base, 2
        while name in names:
            name, k = f"{base}-{k}", k + 1
        names.append(name)
    return names


def arbitrate(pipelines: list[Pipeline], arbiter: str = "shared") -> SharedBudget | None:
    """Give the streams' policies their price of device time under the device budget of their
    configuration (``Config.budget["device"]``: the total for all streams): one shared price
    (returned) or an equal share each (``independent``). Without a device budget nothing changes
    (each policy prices by its own lambdas) and None is returned."""
    if arbiter not in ARBITERS:
        raise ValueError(f"arbiter must be one of {ARBITERS}, got {arbiter!r}")
    spec = pipelines[0].config.budget.get("device") if pipelines else None
    if spec is None:
        return None
    policies = [p.policy for p in pipelines]
    if not all(isinstance(p, HeedfulPolicy) for p in policies):
        raise ValueError("a device budget across streams needs heedful's policy (--policy heedful)")
    total = spec.ms_per_s or 1000.0 * (spec.share or 1.0)
    ceiling = spec.spend == "up-to"
    if arbiter == "independent":
        for policy in policies:
            assert isinstance(policy, HeedfulPolicy)
            policy.share_device(
                BudgetController(target_ms_per_s=total / len(policies), lam=1.0, ceiling=ceiling)
            )
        return None
    shared = SharedBudget(total, clock=time.perf_counter, ceiling=ceiling)
    for policy in policies:
        assert isinstance(policy, HeedfulPolicy)
        policy.share_device(shared.member())
    return shared


_KEPT = ("source", "status", "stopped_by", "frames", "frames_dropped", "latency_ms_mean", "latency_ms_p95")


def run_streams(
    streams: list[Stream],
    out: Path,
    *,
    device: str = "shared",
    arbiter: str = "shared",
    video_out: bool = False,
    max_frames: int | None = None,
    warmup: bool = True,
    log: str = "compact",
    extra_summary: dict | None = None,
    hold_s: float | str = 0.0,
) -> dict[str, Any]:
    """Run every stream (module docstring) until each source ends or a stop (``hold_s``: how long
    each stream's frame waits for the runs it started, :class:`~heedful.runtime.live.LiveRunner`); returns what
    ``streams.json`` in ``out`` holds: each stream's folder and headline figures (or its error),
    the device, the arbiter, the budget and the final shared price."""
    shared = arbitrate([s.pipeline for s in streams], arbiter)
    lock = threading.Lock() if device == "shared" else None
    stop = threading.Event()
    results: dict[str, Any] = {}

    def one(stream: Stream) -> None:
        try:
            with stream.source:
                results[stream.name] = run_source(
                    stream.pipeline, stream.source, stream.out, video_out=video_out, max_frames=max_frames,
                    progress=False, extra_summary=extra_summary, device=device, warmup=warmup, log=log,
                    device_lock=lock, stop=stop, hold_s=hold_s,
                )  # fmt: skip
        except Exception as exc:  # this stream alone: the others go on
            results[stream.name] = exc

    threads = [threading.Thread(target=one, args=(s,), name=f"heedful-stream-{s.name}") for s in streams]
    old = _on_terminate(stop)
    wall0 = time.perf_counter()
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            while thread.is_alive():
                thread.join(0.2)
    except KeyboardInterrupt:
        stop.set()
        for thread in threads:
            thread.join()
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    summary = {
        "streams": {s.name: _headline(s, results.get(s.name)) for s in streams},
        "device": device,
        "arbiter": arbiter if streams and streams[0].pipeline.config.budget.get("device") else None,
        "budget_ms_per_s": shared.controller.target_ms_per_s if shared is not None else None,
        "price_final": shared.price if shared is not None else None,
        "wall_s": time.perf_counter() - wall0,
    }
    write_json_atomic(out / "streams.json", summary)
    return summary


def _headline(stream: Stream, result: Any) -> dict[str, Any]:
    if isinstance(result, BaseException) or result is None:
        return {"out": stream.name, "status": "failed", "error": str(result or "did not run")}
    runs = {name: m.get("runs") for name, m in result.get("modules", {}).items()}
    return {"out": stream.name, **{k: result.get(k) for k in _KEPT}, "runs": runs}


def _on_terminate(stop: threading.Event) -> Any:
    """SIGTERM sets ``stop`` (from the main thread only); returns the handler it replaced."""
    try:
        return signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    except ValueError:  # not the main thread
        return None
