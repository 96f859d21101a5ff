"""The Python API: :func:`track` yields one :class:`~heedful.results.Result` per frame, with the
defaults of ``heedful run`` (the same modules, configuration, policy, task relevance and live
runtime: :func:`make_pipeline` builds the loop for both).

    import heedful

    for result in heedful.track("clip.mp4", objective="eating"):
        people = result.detections[result.detections.class_name == "person"]
        print(result.t, people.xyxy, people.measured, result.poses.xy.shape)
"""

from __future__ import annotations

import json
import warnings
from collections import deque
from collections.abc import Generator, Iterator, Sequence
from functools import partial
from pathlib import Path
from typing import Any

from heedful.config import Config, config_from_data, load_config_file
from heedful.io.sources import FrameSource, open_source
from heedful.pipeline import LOG_LEVELS, Pipeline
from heedful.results import Boxes, KeyPoints, Result
from heedful.timebase import check_hold


def live_policy(name: str) -> Any:
    """The policy called ``name`` for a stream: ``heedful`` and its variants, ``parallel``,
    ``always``, ``interval-N``, ``diff-T``, ``detect-when-lost`` (the oracle needs a trace)."""
    from heedful.bench.policies import make_policy

    if name == "oracle":
        raise ValueError("policy 'oracle' needs the frames that need each module: use `heedful bench`")
    return make_policy(name)


def parse_costs(costs: str | dict[str, float] | None) -> dict[str, float]:
    """Fixed module costs in ms (a GPU's profile, or a repeatable schedule), checked:
    ``{"detector": 17, "pose": 70}``, ``"detector=17,pose=70"`` or a JSON file of them (``heedful
    profile``'s output holds them under ``costs_ms``); any scheduled module may be named (the parts,
    those installed under the entry points); the cost of a module on people is per person."""
    if not costs:
        return {}
    if isinstance(costs, dict):
        pairs: dict[str, Any] = dict(costs)
    elif costs.endswith(".json"):
        path = Path(costs)
        if not path.is_file():
            raise ValueError(f"costs: no such file {path}")
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"costs: {path} is not a JSON file ({exc})") from None
        if not isinstance(data, dict):
            raise ValueError(f"costs: {path} must hold a table of module costs, got {type(data).__name__}")
        if "costs_ms" in data:  # heedful profile's output: its modules' costs (loop, flow and
            # jitter are the benchmark's cost profile's, not a module's)
            inner = data["costs_ms"]
            if not isinstance(inner, dict):
                raise ValueError(f"costs: {path}: costs_ms must be a table")
            pairs = {str(k): v for k, v in inner.items() if k not in ("loop", "flow", "jitter")}
        else:
            pairs = {str(k): v for k, v in data.items()}
    else:
        try:
            pairs = dict(item.split("=", 1) for item in costs.split(",") if item)
        except ValueError:
            raise ValueError(f"costs: {costs!r} must be MODULE=MS pairs, e.g. detector=17,pose=70") from None
    from heedful.stages.plugins import known_modules

    out = {}
    known = known_modules()
    for name, value in pairs.items():
        if name not in known:
            raise ValueError(f"costs: unknown module {name!r}; modules: {', '.join(known)}")
        try:
            ms = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"costs: {name} must be a number of ms, got {value!r}") from None
        if not (ms > 0 and ms < float("inf")):
            raise ValueError(f"costs: {name} must be a finite number of ms > 0, got {ms}")
        out[name] = ms
    return out


def fix_costs(costs: str | dict[str, float] | None, modules: dict[str, Any]) -> None:
    """Set the modules' costs to :func:`parse_costs`'s, fixed (not measured)."""
    for name, ms in parse_costs(costs).items():
        module = modules.get(name)
        if module is not None:
            module.cost.prior_ms, module.cost.fixed = ms, True


def make_pipeline(
    detector: Any,
    pose: Any,
    config: Config | None = None,
    policy: str = "heedful",
    objective: Any = "generic",
    relevance_in: str | None = None,
    objectives_dir: str | None = None,
    stages: list[Any] | None = None,
) -> tuple[Pipeline, Any, Any]:
    """The scheduling loop ``heedful run`` runs: ``policy`` by name (the benchmark's heedful
    variants set the configuration as there, ``heedful-uniform`` runs with relevance 1), task
    relevance for ``objective`` (a name, a file or free text; docs/relevance.md) and, with
    ``relevance_in``, external relevance updates tailed from a JSON-lines file (naming objective
    files only inside ``objectives_dir``); ``stages``: declared modules beyond the detector and
    pose (``heedful.stages.plugins.load_all``). Returns the pipeline, its relevance model and the updates' reader (None without; ``stop()`` it when done)."""
    from heedful.bench.run import config_for, relevance_for
    from heedful.scene.relevance import build_task_relevance

    chosen = live_policy(policy)
    relevance, reader = build_task_relevance(objective, relevance_in, objectives_dir=objectives_dir)
    uniform = policy.partition("@")[0] == "heedful-uniform"
    pipeline = Pipeline(
        detector,
        pose,
        config_for(policy, config or Config()),
        policy=chosen,
        relevance=relevance_for(policy) if uniform else relevance,
        stages=stages or (),
    )
    return pipeline, relevance, reader


def _config(config: Config | dict[str, Any] | str | Path | None) -> Config:
    if config is None:
        return Config()
    if isinstance(config, Config):
        return config
    if isinstance(config, dict):
        return config_from_data(config)
    return config_from_data(load_config_file(config))


def track(
    source: str | int | Path,
    *,
    detector: str = "auto",
    pose: str = "wholebody",
    modules: str | None = None,
    models_dir: str | Path | None = None,
    device: str = "cpu",
    conf: float | None = None,
    classes: list[str] | None = None,
    objective: Any = "generic",
    policy: str = "heedful",
    config: Config | dict[str, Any] | str | Path | None = None,
    costs: str | dict[str, float] | None = None,
    realtime: bool = False,
    fps: float | None = None,
    device_model: str = "separate",
    max_frames: int | None = None,
    relevance_in: str | None = None,
    objectives_dir: str | None = None,
    warmup: bool = True,
    keep_images: bool = True,
    log: str = "compact",
    topic: str | None = None,
    sinks: Sequence[Any] = (),
    hold_s: float | str = 0.0,
) -> Iterator[Result]:
    """Run heedful on ``source`` (a video file, a ROS bag, a camera index or a stream URL) and yield one
    :class:`~heedful.results.Result` per processed frame, as ``heedful run`` would with the same
    options: ``detector`` / ``pose`` / ``models_dir`` (the modules, docs/modules.md), ``modules``
    (the scheduled modules, e.g. "detector,pose,aruco": any installed under the ``heedful.modules``
    entry points, docs/extending.md; default the detector and pose), ``device``
    (their accelerator: cpu, cuda[:N], tensorrt[:N], openvino), ``conf`` / ``classes`` (the
    detections kept: a score threshold, class names),
    ``objective`` (the human's task), ``policy``, ``config`` (a :class:`~heedful.config.Config`,
    its data, or a YAML/TOML file), ``costs`` (fixed module costs, :func:`fix_costs`),
    ``realtime`` (play a file at its own rate, dropping the frames the loop has no time for, as a
    camera does), ``fps`` (a rate for a source without timestamps), ``device_model`` (``separate``:
    the modules run side by side; ``shared``: one at a time), ``max_frames``. The modules, the
    configuration and the source are checked here, before the first frame is read; the workers
    stop when the iterator is closed or exhausted. ``keep_images=False`` drops each frame's image
    (no :meth:`~heedful.results.Result.plot`); ``log``: what each result's record holds,
    "compact" or "full" (docs/output.md; ``heedful run --log``); ``topic``: a bag's image topic
    (``heedful run --topic``; default the bag's only one; an error for a source that is not a bag);
    ``hold_s``: how long a frame waits for the runs it started, so that its result holds them, in
    seconds, or ``"frame"``: up to a frame period, for the runs expected to land within it
    (``heedful run --hold-ms``; docs/streaming.md, "Holding a frame")."""
    if log not in LOG_LEVELS:
        raise ValueError(f"log must be one of {LOG_LEVELS}, got {log!r}")
    check_hold(hold_s)  # here, before the first frame is read (the results are a generator)
    pipeline, stream, reader = _open(
        source, _config(config), detector=detector, pose=pose, modules=modules, models_dir=models_dir,
        device=device, conf=conf, classes=classes, objective=objective, policy=policy, costs=costs,
        realtime=realtime, fps=fps, relevance_in=relevance_in, objectives_dir=objectives_dir, topic=topic,
    )  # fmt: skip
    return _results(
        pipeline, stream, reader, device_model, max_frames, warmup, keep_images, log, sinks, hold_s=hold_s
    )


def build_loop(
    config: Config,
    *,
    detector: str = "auto",
    pose: str = "wholebody",
    modules: str | None = None,
    models_dir: str | Path | None = None,
    device: str = "cpu",
    conf: float | None = None,
    classes: list[str] | None = None,
    costs: str | dict[str, float] | None = None,
    policy: str = "heedful",
    objective: Any = "generic",
    relevance_in: str | None = None,
    objectives_dir: str | None = None,
    wrap: Any = None,
    threads: int | None = None,
) -> tuple[Pipeline, Any, Any]:
    """The modules and the scheduling loop of one stream, as ``heedful run``, :func:`track`,
    :func:`track_many`, ``heedful ros2`` and ``heedful serve`` build them: the detector, the pose
    module and the declared ``modules`` from the registry, ``costs`` fixed (:func:`fix_costs`),
    ``wrap(detector, pose) -> (detector, pose)`` around them when given (``--inject-fault``), and
    :func:`make_pipeline`'s loop; ``threads``: the ONNX detector's CPU threads (several streams
    in one process: heedful.runtime.streams.model_threads). Returns (pipeline, relevance model,
    relevance updates' reader)."""
    from heedful.modules.registry import build_detector, build_pose
    from heedful.stages.plugins import load_all, resolve_modules

    pose_spec, names = resolve_modules(modules, pose)
    det = build_detector(detector, models_dir, device=device, conf=conf, classes=classes, threads=threads)
    pose_module = build_pose(pose_spec, device=device)
    stages = load_all(names)
    fix_costs(costs, {"detector": det, "pose": pose_module, **{s.name: s.module for s in stages}})
    if wrap is not None:
        det, pose_module = wrap(det, pose_module)
    return make_pipeline(det, pose_module, config, policy, objective, relevance_in, objectives_dir, stages)


def _open(source: str | int | Path, cfg: Config, **opts: Any) -> tuple[Pipeline, FrameSource, Any]:
    """One stream of :func:`track` (its options by name): the loop, the source opened, the
    relevance updates' reader (None without)."""
    spec: str | int | Path = int(source) if isinstance(source, str) and source.isdigit() else source
    stream = open_source(spec, fps=opts.pop("fps"), realtime=opts.pop("realtime"), topic=opts.pop("topic"))
    try:
        pipeline, _, reader = build_loop(cfg, **opts)
    except BaseException:
        stream.close()
        raise
    return pipeline, stream, reader


def track_many(
    sources: Sequence[str | int | Path],
    *,
    budget: str | float | None = None,
    arbiter: str = "shared",
    device_model: str = "shared",
    config: Config | dict[str, Any] | str | Path | None = None,
    max_frames: int | None = None,
    warmup: bool = True,
    keep_images: bool = True,
    log: str = "compact",
    **options: Any,
) -> Iterator[tuple[str, Result]]:
    """Several streams on one device (docs/scale.md), as ``heedful run --source A --source B``:
    yields ``(stream, result)`` as each stream's frames are processed, ``stream`` the name of its
    source (:func:`~heedful.runtime.streams.stream_names`). ``budget``: the device's total for all
    streams (ms per s, or a share: ``"50%"``, ``0.5``); ``arbiter``: ``shared`` (one price on device
    time for every stream) or ``independent`` (the budget split equally); ``options``: any of
    :func:`track`'s (detector, pose, policy, objective, realtime, ...), the same for every stream.
    A floor per stream (``Config.max_overdue``, 4 unless the configuration sets one). The streams
    stop when the iterator is closed or exhausted."""
    import queue
    import threading

    from heedful.config import STREAM_MAX_OVERDUE, BudgetSpec
    from heedful.runtime.streams import arbitrate, model_threads, stream_names

    if log not in LOG_LEVELS:
        raise ValueError(f"log must be one of {LOG_LEVELS}, got {log!r}")
    if not sources:
        raise ValueError("track_many needs at least one source")
    unknown = sorted(set(options) - set(_TRACK_OPTIONS))
    if unknown:
        raise TypeError(f"track_many: unknown option {unknown[0]!r}; options: {', '.join(_TRACK_OPTIONS)}")
    cfg = _config(config)
    if cfg.max_overdue is None:
        cfg = cfg.replace(max_overdue=STREAM_MAX_OVERDUE)
    if budget is not None:
        text = str(budget)
        share = float(text[:-1]) / 100.0 if text.endswith("%") else float(text)
        spec = BudgetSpec(share=share) if share <= 1 else BudgetSpec(ms_per_s=share)
        cfg = cfg.replace(budget={**cfg.budget, "device": spec})
    names = stream_names([str(s) for s in sources])
    opened: list[tuple[Pipeline, FrameSource, Any]] = []
    opts = {**_TRACK_OPTIONS, **options}
    opts["threads"] = model_threads(len(sources), str(opts["device"]))
    try:
        for source in sources:
            opened.append(_open(source, cfg, **opts))
    except BaseException:
        for _, stream, reader in opened:
            stream.close()
            if reader is not None:
                reader.stop()
        raise
    arbitrate([p for p, _, _ in opened], arbiter)
    lock = threading.Lock() if device_model == "shared" else None
    out: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=4 * len(opened))
    stop = threading.Event()
    done = object()

    def one(name: str, pipeline: Pipeline, stream: FrameSource, reader: Any) -> None:
        results = _results(
            pipeline, stream, reader, device_model, max_frames, warmup, keep_images, log, device_lock=lock
        )
        try:
            for result in results:
                while not stop.is_set():
                    try:
                        out.put((name, result), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    break
        except Exception as exc:  # handed to the caller, the others stopped
            out.put((name, exc))
        finally:
            results.close()
            out.put((name, done))

    threads = [
        threading.Thread(target=one, args=(name, *o), name=f"heedful-stream-{name}", daemon=True)
        for name, o in zip(names, opened)
    ]
    for thread in threads:
        thread.start()
    running = len(threads)
    try:
        while running:
            name, item = out.get()
            if item is done:
                running -= 1
            elif isinstance(item, Exception):
                raise item
            else:
                yield name, item
    finally:
        stop.set()
        while any(t.is_alive() for t in threads):  # drain so that no stream blocks on a full queue
            try:
                out.get(timeout=0.1)
            except queue.Empty:
                pass


# track's per-stream options and their defaults (track_many takes them by name)
_TRACK_OPTIONS: dict[str, Any] = {
    "detector": "auto", "pose": "wholebody", "modules": None, "models_dir": None, "device": "cpu",
    "conf": None, "classes": None, "objective": "generic", "policy": "heedful", "costs": None,
    "realtime": False, "fps": None, "relevance_in": None, "objectives_dir": None, "topic": None,
}  # fmt: skip


def _results(
    pipeline: Pipeline,
    source: FrameSource,
    reader: Any,
    device_model: str,
    max_frames: int | None,
    warmup: bool,
    keep_images: bool,
    log: str,
    sinks: Sequence[Any] = (),
    device_lock: Any = None,
    hold_s: float | str = 0.0,
) -> Generator[Result, None, None]:
    from heedful.interop.sink import close_all, feed
    from heedful.runtime.live import LiveRunner, warm_up
    from heedful.runtime.offline import frame_line

    runner = LiveRunner(pipeline, device=device_model, device_lock=device_lock, hold_s=hold_s)
    modules = list(pipeline.stages)
    history: deque[list[str]] = deque(maxlen=120)
    sink_errors: dict[str, str] = {}
    try:
        with source:
            if warmup and source.width and source.height:
                warm_up(pipeline, source.width, source.height)
            for count, live in enumerate(runner.frames(source, max_frames)):
                data = frame_line(live, source, pipeline, log, first=count == 0)
                if sinks and live.image is not None:
                    first = count == 0
                    feed(
                        sinks,
                        live.image,
                        log,
                        data,
                        partial(frame_line, live, source, pipeline, first=first),
                        sink_errors,
                    )
                yield Result(
                    live.index,
                    live.t,
                    live.image if keep_images else None,
                    Boxes.from_records(data["tracks"]),
                    KeyPoints.from_records(data["poses"]),
                    dict(live.record.decisions),
                    data,
                    modules,
                    list(history),
                )
                live.image = None
                history.append(live.started)
    finally:
        runner.close()
        close_all(sinks, sink_errors)
        for name, problem in sink_errors.items():
            warnings.warn(f"heedful: the {name} recording failed: {problem}", RuntimeWarning, stacklevel=2)
        if reader is not None:
            reader.stop()
