"""Live streams on Ray: ``heedful serve`` (docs/scale.md).

- **A stream actor per stream** (:class:`LiveStream`) owns its source: it opens the file, camera or
  URL where it runs, so frames never cross the network, and runs heedful's live loop on it
  (``run_source``: frames.jsonl and summary.json in its folder, on its node), its price of
  device time the device actor's (heedful.scale.device, one per device, the shared arbiter).
- **Model-worker actors** (``model_actors``): one per module, placed by Ray's resources
  (``num_gpus``, ``num_cpus``), shared by every stream; a worker runs one call at a time, so the
  streams' runs queue on it as on one device. Without them each stream runs its own modules.
- **The registry actor** (:class:`Registry`, named ``heedful-registry`` in the ``heedful``
  namespace) adds and removes streams while running and gathers their state; a Ray Serve
  deployment (:class:`Endpoint`) serves it over HTTP (``127.0.0.1`` by default):
  ``GET /heedful`` (every stream's state), ``POST /heedful`` with ``{"source": ..., "name": ...}``
  (add one), ``DELETE /heedful/<name>`` (stop and remove one); ``heedful serve --status``,
  ``--add`` and ``--remove`` are the same calls from the command line.
"""

from __future__ import annotations

import collections
import functools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

NAMESPACE = "heedful"
REGISTRY = "heedful-registry"
ROUTE = "/heedful"


@dataclass
class StreamSpec:
    """What a stream actor builds its stream from (picklable): the source, where its outputs go,
    and ``heedful run``'s choices. ``detector_factory`` / ``pose_factory``: callables building the
    modules (default: the registry's, from ``detector``, ``pose``, ``models_dir``, ``device``)."""

    source: str
    out: str
    name: str = ""
    detector: str = "auto"
    pose: str = "wholebody"
    models_dir: str | None = None
    device: str = "cpu"
    policy: str = "heedful"
    config: dict = field(default_factory=dict)
    objective: str = "generic"
    realtime: bool = False
    fps: float | None = None
    device_model: str = "shared"
    max_frames: int | None = None
    log: str = "compact"
    threads: int | None = None  # an ONNX detector's CPU threads (runtime.streams.model_threads)
    detector_factory: Any = None
    pose_factory: Any = None

    def factories(self) -> tuple[Any, Any]:
        from heedful.modules.registry import build_detector, build_pose

        det = self.detector_factory or functools.partial(
            build_detector, self.detector, self.models_dir, device=self.device, threads=self.threads
        )
        pose = self.pose_factory or functools.partial(build_pose, self.pose, device=self.device)
        return det, pose


class ModelWorker:
    """A module in its own actor, shared by the streams (module docstring): ``run`` returns its
    output and its measured times, which the caller feeds to its own cost estimate."""

    def __init__(self, factory: Any) -> None:
        self.module = factory()
        self.runs = 0

    def run(self, *args: Any) -> tuple[Any, list[float]]:
        from heedful.runtime.workers import run_times

        self.runs += 1
        out = self.module(*args)
        return out, run_times(self.module)

    def state(self) -> dict[str, Any]:
        return {"backend": getattr(self.module, "backend", type(self.module).__name__), "runs": self.runs}


class _ActorCall:
    """A stage's runs made by a :class:`ModelWorker` (the live runtime's ``calls``)."""

    def __init__(self, worker: Any, module: Any) -> None:
        from heedful.scale import ray

        self.worker, self.module, self._ray = worker, module, ray()

    def __call__(self, *args: Any) -> Any:
        from heedful.runtime.workers import record_times

        out, ms = self._ray.get(self.worker.run.remote(*args))
        record_times(self.module, ms)
        return out


class LiveStream:
    """One live stream inside its actor (module docstring)."""

    def __init__(self, spec: StreamSpec, device: Any, workers: dict[str, Any] | None = None) -> None:
        from heedful.api import make_pipeline
        from heedful.config import config_from_data
        from heedful.io.outdir import claim
        from heedful.io.sources import open_source
        from heedful.policy import HeedfulPolicy
        from heedful.scale import ray
        from heedful.scale.device import RemotePrice

        self.spec = spec
        make_det, make_pose = spec.factories()
        detector, pose = make_det(), make_pose()
        self.pipeline, _, _ = make_pipeline(
            detector, pose, config_from_data(dict(spec.config)), spec.policy, spec.objective
        )
        priced = ray().get(device.state.remote())["budget_ms_per_s"] is not None
        if priced:
            if not isinstance(self.pipeline.policy, HeedfulPolicy):
                raise ValueError("a device budget across streams needs heedful's policy (--policy heedful)")
            self.pipeline.policy.share_device(RemotePrice(device, wait=False))
        self.calls: dict[str, Callable[..., Any]] = {}
        for name, worker in (workers or {}).items():
            if name in self.pipeline.stages:
                self.calls[name] = _ActorCall(worker, self.pipeline.stages[name].module)
        spec_source: str | int = int(spec.source) if str(spec.source).isdigit() else spec.source
        self.source = open_source(spec_source, fps=spec.fps, realtime=spec.realtime)
        self.out = claim(spec.out, "run", exist_ok=True)
        self.stop_event = threading.Event()
        self.frames = 0
        self.runs: collections.Counter[str] = collections.Counter()
        self.latency: collections.deque[float] = collections.deque(maxlen=300)
        self.summary: dict | None = None
        self.error: str | None = None
        self.started = time.time()
        self.thread = threading.Thread(target=self._run, name=f"heedful-stream-{spec.name}", daemon=True)
        self.thread.start()

    def _on_frame(self, line: dict) -> None:
        self.frames += 1
        self.runs.update(line.get("ran") or [])
        if line.get("latency_ms") is not None:
            self.latency.append(float(line["latency_ms"]))

    def _run(self) -> None:
        from heedful.runtime.offline import run_source

        spec = self.spec
        try:
            with self.source:
                self.summary = run_source(
                    self.pipeline, self.source, self.out, max_frames=spec.max_frames, progress=False,
                    device=spec.device_model, warmup=True, log=spec.log, stop=self.stop_event,
                    on_frame=self._on_frame, calls=self.calls,
                )  # fmt: skip
        except Exception as exc:  # reported in the state; the other streams go on
            self.error = f"{type(exc).__name__}: {exc}"

    def state(self) -> dict[str, Any]:
        """What the stream did so far: status, frames, the modules' runs, the recent p95 latency."""
        if self.error is not None:
            status = "failed"
        elif self.thread.is_alive():
            status = "running"
        else:
            status = (self.summary or {}).get("status", "finished")
        lat = float(np.percentile(list(self.latency), 95)) if self.latency else None
        out = {
            "name": self.spec.name,
            "source": str(self.spec.source),
            "out": str(self.out),
            "status": status,
            "frames": self.frames,
            "runs": dict(self.runs),
            "latency_ms_p95_recent": lat,
            "uptime_s": time.time() - self.started,
        }
        if self.error is not None:
            out["error"] = self.error
        if self.summary is not None:
            out["latency_ms_p95"] = self.summary.get("latency_ms_p95")
            out["frames_dropped"] = self.summary.get("frames_dropped")
        return out

    def done(self) -> bool:
        return not self.thread.is_alive()

    def stop(self) -> dict[str, Any]:
        self.stop_event.set()
        self.thread.join()
        return self.state()


class Registry:
    """The streams of one ``heedful serve`` (module docstring): their actors, the device actor,
    the model workers; ``defaults``: the spec new streams start from (``add`` sets the source)."""

    def __init__(self, defaults: StreamSpec, device: Any, workers: dict[str, Any] | None = None) -> None:
        self.defaults, self.device, self.workers = defaults, device, workers or {}
        self.streams: dict[str, Any] = {}
        self.ended: dict[str, dict] = {}

    def add(self, source: str, name: str | None = None) -> str:
        from heedful.runtime.streams import stream_names
        from heedful.scale import ray

        taken = [*self.streams, *self.ended]
        if name:
            if name in taken:
                raise ValueError(f"a stream named {name!r} exists already")
            chosen = name
        else:
            chosen = stream_names([*taken, source])[-1]
        spec = replace(self.defaults, source=source, name=chosen, out=str(Path(self.defaults.out) / chosen))
        from heedful.io.outdir import add_outputs

        add_outputs(self.defaults.out, [chosen])  # the serve's folder: this stream's is heedful's too
        actor = ray().remote(LiveStream).options(num_cpus=0, max_concurrency=4)
        handle = actor.remote(spec, self.device, self.workers)
        ray().get(handle.state.remote())  # built: a bad source fails here, named
        self.streams[chosen] = handle
        return chosen

    def remove(self, name: str) -> dict[str, Any]:
        from heedful.scale import ray

        if name not in self.streams:
            raise KeyError(f"no stream named {name!r} (streams: {', '.join(self.streams) or 'none'})")
        handle = self.streams.pop(name)
        state = ray().get(handle.stop.remote())
        ray().kill(handle)
        self.ended[name] = state
        return state

    def state(self) -> dict[str, Any]:
        from heedful.scale import ray

        rt = ray()
        live = dict(zip(self.streams, rt.get([h.state.remote() for h in self.streams.values()])))
        workers = dict(zip(self.workers, rt.get([w.state.remote() for w in self.workers.values()])))
        return {
            "streams": {**self.ended, **live},
            "device": rt.get(self.device.state.remote()),
            "workers": workers,
        }

    def all_done(self) -> bool:
        from heedful.scale import ray

        return all(ray().get([h.done.remote() for h in self.streams.values()]))

    def stop_all(self) -> dict[str, Any]:
        for name in list(self.streams):
            self.remove(name)
        return self.state()


class Endpoint:
    """The Ray Serve deployment over the registry (module docstring's routes)."""

    def __init__(self) -> None:
        from heedful.scale import ray

        self.registry = ray().get_actor(REGISTRY, namespace=NAMESPACE)

    async def __call__(self, request: Any) -> Any:
        from starlette.responses import JSONResponse

        path = request.url.path.rstrip("/")
        tail = path.split(ROUTE, 1)[1].strip("/") if ROUTE in path else ""
        try:
            if request.method == "GET":
                return JSONResponse(await self.registry.state.remote())
            if request.method == "POST" and not tail:
                body = await request.json()
                if not isinstance(body, dict) or not isinstance(body.get("source"), str):
                    return JSONResponse({"error": 'POST {"source": "...", "name": "..."}'}, status_code=400)
                name = await self.registry.add.remote(body["source"], body.get("name"))
                return JSONResponse({"added": name}, status_code=201)
            if request.method == "DELETE" and tail:
                return JSONResponse({"removed": await self.registry.remove.remote(tail)})
        except Exception as exc:  # a bad source, an unknown name: said, the server goes on
            return JSONResponse({"error": str(getattr(exc, "cause", None) or exc)}, status_code=400)
        return JSONResponse({"error": f"{request.method} {path}: see docs/scale.md"}, status_code=404)


def start(
    defaults: StreamSpec,
    sources: list[str],
    *,
    budget_ms_per_s: float | None = None,
    port: int = 8000,
    host: str = "127.0.0.1",
    model_actors: bool = False,
    num_gpus: float = 0.0,
    num_cpus: float = 1.0,
) -> Any:
    """Ray Serve on ``host:port`` with the registry, the device actor and the streams of ``sources``
    (Ray initialised by the caller: heedful.scale.init); returns the registry's handle."""
    from heedful.scale import ray
    from heedful.scale.device import device_actor

    rt = ray()
    from ray import serve

    device = device_actor(budget_ms_per_s, live=True)
    workers: dict[str, Any] = {}
    if model_actors:
        make_det, make_pose = defaults.factories()
        worker = rt.remote(ModelWorker).options(num_gpus=num_gpus, num_cpus=num_cpus, max_concurrency=1)
        workers["detector"] = worker.remote(make_det)
        if defaults.pose != "none" or defaults.pose_factory is not None:
            workers["pose"] = worker.remote(make_pose)
    registry = (
        rt.remote(Registry)
        .options(name=REGISTRY, namespace=NAMESPACE, num_cpus=0, max_concurrency=8)
        .remote(defaults, device, workers)
    )
    try:
        for source in sources:
            rt.get(registry.add.remote(source))
        serve.start(http_options={"host": host, "port": port})
        serve.run(
            serve.deployment(Endpoint, name="heedful", ray_actor_options={"num_cpus": 0}).bind(),
            route_prefix=ROUTE,
        )
    except BaseException:
        # a start that failed leaves nothing behind: the streams it began write their summaries,
        # and the registry's name is free for the next start
        try:
            stop(registry)
        except Exception:
            rt.kill(registry)
            _released(rt)
        raise
    return registry


def stop(registry: Any) -> dict[str, Any]:
    """Every stream stopped (each writes its summary), Serve and the actors shut down; the last state."""
    from heedful.scale import ray

    rt = ray()
    from ray import serve

    state = rt.get(registry.stop_all.remote())
    serve.shutdown()
    rt.kill(registry)
    _released(rt)
    return state


def _released(rt: Any, tries: int = 600) -> None:
    """Wait until the killed registry's name is free (Ray releases it asynchronously: a start
    right after a stop could otherwise find it taken); at most ``tries`` polls 0.05 s apart."""
    for _ in range(tries):
        try:
            rt.get_actor(REGISTRY, namespace=NAMESPACE)
        except ValueError:
            return
        time.sleep(0.05)
