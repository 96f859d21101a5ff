"""The ``heedful`` command line: ``run`` (the main job), ``profile`` (module costs) and ``trace``
(every module on every frame, the benchmark's reference)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from heedful import __version__
from heedful.modules.accel import DEVICE_HELP
from heedful.timebase import HOLD_FRAME

OBJECTIVE_HELP = "the human's task: generic | reading | eating | walking | assembly | FILE | 'free text'"


def _config_data(args: argparse.Namespace) -> dict[str, Any]:
    """Config file first, then the flags that were given (flags win)."""
    from heedful.config import load_config_file

    data: dict[str, Any] = load_config_file(args.config) if args.config else {}
    if args.variant:
        data["variant"] = args.variant
    if args.pose_mode:
        data["pose_mode"] = args.pose_mode
    for module in ("detector", "pose"):
        lam = getattr(args, f"lambda_{module}")
        if lam is not None:
            data.setdefault("lambdas", {})[module] = lam
        budget = getattr(args, f"budget_{module}")
        if budget is not None:
            data.setdefault("budget", {})[module] = _budget(budget, f"--budget-{module}")
    if getattr(args, "budget", None) is not None:
        data.setdefault("budget", {})["device"] = _budget(args.budget, "--budget")
    spend = getattr(args, "budget_spend", None)
    if spend is not None:
        if not data.get("budget"):
            raise SystemExit(
                "--budget-spend needs a budget: give --budget (or --budget-detector / --budget-pose)"
            )
        for spec in data["budget"].values():
            spec["spend"] = spend
    return data


def _hold_ms(text: str) -> float:
    """``--hold-ms``: milliseconds >= 0, or ``frame`` (inf: up to a frame period, for the runs
    expected to land within it; heedful.timebase.check_hold)."""
    if text == HOLD_FRAME:
        return float("inf")
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(
            f"--hold-ms must be a number of ms >= 0 (e.g. 30) or {HOLD_FRAME!r}, got {text!r}"
        )
    return value


def _budget(text: str, flag: str) -> dict[str, float]:
    """``25`` (ms of module time per s of video) or ``30%`` (share of every-frame compute)."""
    try:
        if text.endswith("%"):
            return {"share": float(text[:-1]) / 100.0}
        return {"ms_per_s": float(text)}
    except ValueError:
        raise SystemExit(
            f"{flag} must be ms per second (e.g. 25) or a share (e.g. 30%), got {text!r}"
        ) from None


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--detector",
        default="auto",
        help="auto | yolox | picodet | fastestdet | onnx:PATH | mediapipe | yolo:MODEL",
    )
    p.add_argument("--pose", default="wholebody", help="wholebody | parts | body | rtm:PATH | none")
    p.add_argument(
        "--models-dir",
        default=None,
        help="folder with the COCO ONNX models (default: $HEEDFUL_MODELS or ../shared/data/models)",
    )
    p.add_argument(
        "--verbose",
        action="store_true",
        help="let the models' native log lines through (MediaPipe's, TFLite's: hidden by default)",
    )


def cmd_run(args: argparse.Namespace) -> int:
    from heedful.api import live_policy, parse_costs
    from heedful.config import ConfigError, config_from_data
    from heedful.io.outdir import OutputFolderError, claim
    from heedful.io.sources import SourceError, open_source
    from heedful.runtime.offline import display_problem, run_source
    from heedful.scene.objectives import resolve_objective
    from heedful.stages.plugins import resolve_modules

    problem = display_problem() if args.show else None
    if problem:
        print(f"heedful: {problem}; write the annotated video with --video-out instead", file=sys.stderr)
        return 2
    # every argument is checked before a model is loaded or --out is touched
    try:
        config = config_from_data(_config_data(args))
    except ConfigError as exc:
        print(f"heedful: bad configuration: {exc}", file=sys.stderr)
        return 2
    try:
        resolve_modules(args.modules, args.pose)  # checked before anything is built
        injections = _fault_specs(args.inject_fault)
        parse_costs(args.costs)
        live_policy(args.policy)
        objective = resolve_objective(args.objective)  # once: a sentence runs the semantic model
        if len(args.source) == 1:  # several: the group's folder and each stream's, checked there
            claim(args.out, "run", args.exist_ok, dry_run=True)
        recordings = _recordings(args)
    except (ValueError, FileNotFoundError, ImportError) as exc:  # OutputFolderError is a ValueError
        prefix = "--" if str(exc).startswith("costs:") else ""
        print(f"heedful: {prefix}{exc}", file=sys.stderr)
        return 2
    if len(args.source) > 1:
        return _run_streams(args, config, injections, objective, recordings)
    spec: str | int = int(args.source[0]) if args.source[0].isdigit() else args.source[0]
    try:
        source = open_source(spec, fps=args.fps, realtime=args.realtime, topic=args.topic)
    except SourceError as exc:
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    try:
        detector, pose, stages, pipeline, relevance, relevance_in = _build_loop(
            args, config, injections, objective
        )
    except (FileNotFoundError, ValueError, ImportError) as exc:
        source.close()
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    print(f"heedful: {modules_note(detector, pose, stages)}", file=sys.stderr)
    try:
        out = claim(args.out, "run", args.exist_ok)  # an earlier run's files go only now
    except OutputFolderError as exc:
        source.close()
        if relevance_in is not None:
            relevance_in.stop()
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    extra = {"relevance": {"objective": relevance.objective.to_dict(), "events": relevance.events}}
    try:  # a bag source's own clock (ns) stamps the recordings, so they line up with the bag
        sinks = [make(time_base_ns=int(getattr(source, "time_base_ns", 0) or 0)) for make in recordings]
    except (OSError, ValueError, RuntimeError) as exc:
        source.close()
        if relevance_in is not None:
            relevance_in.stop()
        print(f"heedful: cannot start a recording: {exc}", file=sys.stderr)
        return 2
    try:
        with source:
            summary = run_source(
                pipeline,
                source,
                out,
                video_out=args.video_out,
                max_frames=args.max_frames,
                progress=not args.quiet,
                extra_summary=extra,
                device=args.device_model,
                warmup=True,
                log=args.log,
                show=args.show,
                sinks=sinks,
                hold_s=args.hold_ms / 1000.0,
            )
    finally:
        if relevance_in is not None:
            relevance_in.stop()
    mods = ", ".join(f"{k} {v['runs']}/{summary['frames']} frames" for k, v in summary["modules"].items())
    lat = summary["latency_ms_p95"]
    live = f"{summary['frames_dropped']} dropped, latency p95 {lat:.0f} ms" if lat is not None else ""
    print(
        f"heedful: {summary['frames']} frames ({summary['stopped_by']}; {live}); ran {mods}; outputs in {out}"
    )
    for name, problem in summary.get("sink_errors", {}).items():
        print(f"heedful: the {name} recording failed: {problem}", file=sys.stderr)
    faults = _fault_line(summary.get("faults", {}))
    if faults:
        print(f"heedful: module faults: {faults} (frames.jsonl 'faults', docs/reliability.md)")
    if summary["status"] == "failed":  # the source died mid-run: what came before it is kept
        print(f"heedful: {summary['stopped_by']}; the frames before it are in {out}", file=sys.stderr)
        return 3
    return 0


def _build_loop(
    args: argparse.Namespace, config: Any, injections: list, objective: Any, threads: int | None = None
) -> tuple[Any, Any, list[Any], Any, Any, Any]:
    """The modules and the scheduling loop of one stream of ``heedful run`` (heedful.api.build_loop):
    (detector, pose, the declared stages, the pipeline, its relevance model, the relevance updates'
    reader or None)."""
    from heedful.api import build_loop

    classes = [c.strip() for c in args.classes.split(",") if c.strip()] if args.classes else None
    pipeline, relevance, relevance_in = build_loop(
        config, detector=args.detector, pose=args.pose, modules=args.modules, models_dir=args.models_dir, device=args.device, conf=args.conf, classes=classes,
        costs=args.costs, policy=args.policy, objective=objective, relevance_in=args.relevance_in,
        objectives_dir=args.objectives_dir, wrap=lambda det, pose: _inject_faults(injections, args.fault_seed, det, pose),
        threads=threads,
    )  # fmt: skip
    stages = [stage for stage in pipeline.stages.values() if not stage.builtin]
    return pipeline.detector, pipeline.pose, stages, pipeline, relevance, relevance_in


def _run_streams(
    args: argparse.Namespace, config: Any, injections: list, objective: Any, recordings: list[Any]
) -> int:
    """``heedful run --source A --source B ...``: every stream on one device, each written to
    ``--out/<stream>/``, ``streams.json`` beside them (heedful.runtime.streams)."""
    from heedful.io.outdir import OutputFolderError, claim
    from heedful.io.sources import SourceError, open_source
    from heedful.runtime.streams import Stream, model_threads, run_streams, stream_names

    refused = [flag for flag, on in (("--show", args.show), ("--relevance-in", args.relevance_in)) if on]
    if recordings:
        refused.append("--mcap/--rerun")
    if refused:
        print(
            f"heedful: {', '.join(refused)} takes one source; run each stream on its own for it",
            file=sys.stderr,
        )
        return 2
    if config.max_overdue is None:  # several streams: a floor per stream (docs/scale.md)
        from heedful.config import STREAM_MAX_OVERDUE

        config = config.replace(max_overdue=STREAM_MAX_OVERDUE)
    folders = stream_names(args.source)
    try:
        claim(args.out, "streams", args.exist_ok, dry_run=True, extra=tuple(folders))
        for name in folders:
            claim(Path(args.out) / name, "run", args.exist_ok, dry_run=True)
    except OutputFolderError as exc:
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    sources: list[Any] = []
    loops: list[Any] = []
    threads = model_threads(len(args.source), args.device)  # the cores the loops leave
    try:
        for spec in args.source:
            sources.append(
                open_source(
                    int(spec) if spec.isdigit() else spec,
                    fps=args.fps,
                    realtime=args.realtime,
                    topic=args.topic,
                )
            )
        for name in folders:
            loops.append(_build_loop(args, config, injections, objective, threads))
            if name == folders[0]:
                each = f"each of {len(folders)} streams"
                if threads is not None:
                    each += f"; ONNX models on {threads} CPU thread{'s' if threads > 1 else ''} each"
                print(f"heedful: {modules_note(*loops[0][:3])} ({each})", file=sys.stderr)
    except (SourceError, FileNotFoundError, ValueError, ImportError) as exc:
        for source in sources:
            source.close()
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    out = claim(args.out, "streams", args.exist_ok, extra=tuple(folders))
    streams = []
    for name, source, loop in zip(folders, sources, loops):
        folder = claim(out / name, "run", args.exist_ok)
        streams.append(Stream(name, loop[3], source, folder))
    extra = {"relevance": {"objective": loops[0][4].objective.to_dict()}}
    try:
        summary = run_streams(
            streams, out, device=args.device_model, arbiter=args.arbiter, video_out=args.video_out,
            max_frames=args.max_frames, warmup=True, log=args.log, extra_summary=extra,
            hold_s=args.hold_ms / 1000.0,
        )  # fmt: skip
    except ValueError as exc:  # a budget across streams under a baseline policy
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    failed = 0
    for name, figures in summary["streams"].items():
        if figures["status"] == "failed" and "error" in figures:
            failed += 1
            print(f"heedful: stream {name}: {figures['error']}", file=sys.stderr)
            continue
        lat = figures.get("latency_ms_p95")
        runs = ", ".join(f"{k} {v}" for k, v in figures["runs"].items())
        print(
            f"heedful: {name}: {figures['frames']} frames ({figures['stopped_by']}; {figures['frames_dropped']} "
            f"dropped, latency p95 {lat:.0f} ms); ran {runs}"
            if lat is not None
            else f"heedful: {name}: no frames"
        )
    print(f"heedful: {len(streams)} streams; outputs in {out}/<stream>/, summary in {out}/streams.json")
    return 3 if failed else 0


def _recordings(args: argparse.Namespace) -> list[Any]:
    """The recordings asked for (--mcap, --rerun, --rerun-serve), checked before any work (the
    extra installed, the path free or heedful's own): each entry builds its sink when called."""
    from functools import partial

    from heedful.interop.files import claim_file

    makers: list[Any] = []
    if args.mcap_ros2 and not args.mcap:
        raise ValueError("--mcap-ros2 needs --mcap FILE (the file to write the ROS 2 messages into)")
    if args.mcap:
        from heedful.interop import mcap_out

        mcap_out.check_installed(ros2=args.mcap_ros2)
        path = claim_file(args.mcap, "--mcap", args.exist_ok, mcap_out.is_own)
        makers.append(partial(mcap_out.McapSink, path, ros2=args.mcap_ros2))
    if args.rerun or args.rerun_serve:
        from heedful.interop import rerun_out

        rerun_out.check_installed()
        rrd = claim_file(args.rerun, "--rerun", args.exist_ok, rerun_out.is_own) if args.rerun else None
        makers.append(partial(rerun_out.RerunSink, rrd, serve=args.rerun_serve))
    return makers


def _fault_specs(specs: list[str] | None) -> list[tuple[str, dict[str, Any]]]:
    """``--inject-fault MODULE:KIND[:RATE[:GARBAGE]]`` (repeatable), checked before any work."""
    from heedful.modules.faults import parse_fault_spec

    return [parse_fault_spec(spec) for spec in specs or []]


def _inject_faults(
    injections: list[tuple[str, dict[str, Any]]], seed: int, detector: Any, pose: Any
) -> tuple[Any, Any]:
    """Wrap each module named by ``--inject-fault`` in a
    :class:`~heedful.modules.faults.FaultInjector` (docs/reliability.md)."""
    from heedful.modules.faults import FaultInjector

    modules = {"detector": detector, "pose": pose}
    for i, (name, kwargs) in enumerate(injections):
        if modules[name] is None:
            raise ValueError(f"--inject-fault: there is no {name} module to inject into (--pose none)")
        modules[name] = FaultInjector(modules[name], seed=seed + i, **kwargs)
    return modules["detector"], modules["pose"]


def _fault_line(faults: dict[str, Any]) -> str:
    """``detector 5 (error 3, timeout 2; degraded 2.5 s)`` per module with faults."""
    parts = []
    for name, figures in faults.items():
        if not figures.get("total"):
            continue
        kinds = ", ".join(f"{kind} {n}" for kind, n in figures["counts"].items() if n)
        parts.append(f"{name} {figures['total']} ({kinds}; degraded {figures['degraded_s']:.1f} s)")
    return "; ".join(parts)


def cmd_modules(args: argparse.Namespace) -> int:
    """The modules ``--modules`` may name: the built-in detector and pose (as ``--detector`` and
    ``--pose`` choose them) and every stage installed under the ``heedful.modules`` entry points,
    each with what it runs on, what it depends on, its backend and its cost estimate (the prior the
    scheduler starts from; ``heedful profile`` measures the built-in ones on this machine)."""
    from heedful.modules.registry import build_detector, build_pose
    from heedful.stages.parts import build_part_stages
    from heedful.stages.plugins import GROUP, installed, load

    rows = [("module", "runs on", "depends on", "backend", "cost estimate", "from")]
    detector = build_detector(args.detector, args.models_dir)
    rows.append(("detector", "frame", "-", detector.backend, f"{detector.cost.prior_ms:.0f} ms", "built in"))
    pose = build_pose(args.pose)
    if pose is not None:
        cost = f"{pose.cost.prior_ms:.0f} ms per person"
        rows.append(("pose", "people", "detector", pose.backend, cost, "built in"))
    for part in build_part_stages(["body", "hands", "face"]):  # the whole body's parts
        deps, cost = ",".join(part.depends_on), f"{part.module.cost.prior_ms:.0f} ms per person"
        rows.append((part.name, part.runs_on, deps, part.module.backend, cost, "built in"))
    for name, ep in sorted(installed().items()):
        origin = f"{ep.dist.name} {ep.dist.version}" if ep.dist is not None else ep.value
        try:
            stage = load(name)
        except Exception as exc:  # one broken plugin does not hide the others
            rows.append((name, "?", "?", f"not loadable: {exc}", "?", origin))
            continue
        unit = " per person" if stage.runs_on == "people" else ""
        deps = ",".join(stage.depends_on) or "-"
        cost = f"{stage.module.cost.prior_ms:.0f} ms{unit}"
        rows.append((name, stage.runs_on, deps, str(stage.module.backend), cost, origin))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
    if not installed():
        print(f"(no module installed under the {GROUP!r} entry points: docs/extending.md)")
    return 0


def cmd_profile(args: argparse.Namespace) -> int:
    from heedful.modules.profile import profile_modules

    result = profile_modules(
        args.detector, args.pose, args.models_dir, args.source, args.frames, device=args.device
    )
    print(json.dumps(result, indent=2))
    for warning in result["warnings"]:
        print(f"heedful: warning: {warning}", file=sys.stderr)
    if args.out:
        from heedful.io.sinks import write_json_atomic

        write_json_atomic(args.out, result)
        print(f"heedful: profile written to {args.out}")
    return 0


def cmd_ros2(args: argparse.Namespace) -> int:
    from heedful.interop.ros2_node import main as ros2_main

    return ros2_main([a for a in getattr(args, "ros_args", []) if a != "--verbose"])


def cmd_trace(args: argparse.Namespace) -> int:
    import time

    from heedful.bench.trace import TraceInterrupted, record_trace
    from heedful.bench.trace_io import TraceError, check_trace_folder, save_trace
    from heedful.io.sources import SourceError
    from heedful.modules.registry import build_detector, build_pose

    try:
        check_trace_folder(args.out, replace=args.exist_ok)  # before any model loads
    except TraceError as exc:
        print(f"heedful: --out {exc}", file=sys.stderr)
        return 2
    try:
        detector = build_detector(args.detector, args.models_dir)
        pose = build_pose(args.pose)
    except (FileNotFoundError, ValueError, ImportError) as exc:
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    settings = {"detector": args.detector, "pose": args.pose, "models_dir": args.models_dir}
    start = time.perf_counter()
    try:
        trace = record_trace(
            args.source,
            detector,
            pose,
            fps=args.fps,
            progress=not args.quiet,
            max_frames=args.max_frames,
            settings=settings,
        )
    except TraceInterrupted as exc:  # a module raised: keep the frames traced before it
        out = save_trace(exc.trace, args.out)
        print(f"heedful: {exc}; saved in {out} (meta.json: truncated, stopped)", file=sys.stderr)
        return 1
    except (SourceError, ValueError) as exc:
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    out = save_trace(trace, args.out)
    size = sum(f.stat().st_size for f in out.iterdir()) / 1e6
    print(
        f"heedful: traced {len(trace)} frames, {len(trace.det_xyxy)} detections, {len(trace.crop_xyxy)} "
        f"pose crops in {time.perf_counter() - start:.1f} s; {size:.2f} MB in {out}"
    )
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from heedful.bench.command import run_bench
    from heedful.bench.trace import TraceInterrupted
    from heedful.io.sources import SourceError

    if args.device != "cpu":
        print(
            f"heedful: --device {args.device}: the benchmark traces on the CPU; give a GPU's module costs "
            "with --costs (a cost profile, docs/benchmark.md) and the scheduling device with --device-model",
            file=sys.stderr,
        )
        return 2
    try:
        results = run_bench(
            args.source,
            args.out,
            fps=args.fps,
            device=args.device_model,
            costs_file=args.costs,
            policies=args.policies.split(",") if args.policies else None,
            sweeps=not args.no_sweeps,
            cache=args.cache,
            detector=args.detector,
            pose=args.pose,
            models_dir=args.models_dir,
            max_frames=args.max_frames,
            progress=not args.quiet,
            objective=args.objective,
            live=args.live,
            gt=args.gt,
            seeds=args.seeds,
            pose_outputs=args.pose_outputs,
            workers=args.workers,
            hold_ms=args.hold_ms,
            exist_ok=args.exist_ok,
            streams=args.streams,
            budget=_share(args.budget) if args.budget is not None else None,
        )
    except TraceInterrupted as exc:  # nothing cached: a benchmark needs every frame of the clip traced
        print(f"heedful: tracing for the benchmark stopped: {exc}; no trace cached", file=sys.stderr)
        return 1
    except (SourceError, FileNotFoundError, ValueError, ImportError) as exc:
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    what = f"{args.streams} streams" if args.streams is not None else f"{len(results['clips'])} clips"
    print(f"heedful: {what} benchmarked; results in {args.out}/results.json and results.md")
    return 0


def _share(text: str) -> float:
    """``--budget`` of ``heedful bench --streams``: a share of the device, ``50%`` or ``0.5``."""
    try:
        value = float(text[:-1]) / 100.0 if text.endswith("%") else float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value <= 1:
        raise SystemExit(f"--budget must be a share of the device like 50% (or 0.5), got {text!r}")
    return value


def _positive(text: str) -> float:
    """A finite number > 0 (``--fps``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def _count(text: str) -> int:
    """A whole number >= 1 (``--max-frames``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _device(text: str) -> str:
    """``--device``: an accelerator (heedful.modules.accel), refusing the old scheduling values."""
    from heedful.modules.accel import parse_device

    try:
        parse_device(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def modules_note(detector: Any, pose: Any, stages: list[Any] = ()) -> str:  # type: ignore[assignment]
    """The one-line note of the modules a run uses: each backend, its device and why, if it is
    not the one asked for (``stages``: the declared ones beyond detector and pose)."""
    parts = []
    named = [("detector", detector), ("pose", pose), *((st.name, st.module) for st in stages)]
    for name, module in named:
        if module is None:
            parts.append(f"{name} none")
            continue
        notes = [n for n in (getattr(module, "choice_note", ""), getattr(module, "device_note", "")) if n]
        parts.append(
            f"{name} {module.backend} on {module.device}" + (f" ({'; '.join(notes)})" if notes else "")
        )
    return "; ".join(parts)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="heedful", description=__doc__)
    parser.add_argument("--version", action="version", version=f"heedful {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="schedule perception modules over a video, camera or stream")
    run.add_argument(
        "--source",
        action="append",
        required=True,
        help="video file, bag, camera index or stream URL; repeat it for several streams on one device, "
        "each written to --out/<stream>/ (docs/scale.md)",
    )
    run.add_argument(
        "--arbiter",
        choices=("shared", "independent"),
        default="shared",
        help="several sources under --budget: one price on device time for all streams (shared) or "
        "the budget split equally (independent)",
    )
    run.add_argument("--out", required=True, help="output folder")
    _add_common(run)
    run.add_argument("--config", default=None, help="YAML or TOML config file (docs/config.md)")
    run.add_argument("--variant", choices=("heedful", "paper"), default=None)
    run.add_argument("--pose-mode", choices=("person", "frame"), default=None)
    run.add_argument("--lambda-detector", type=float, default=None, help="nats per ms")
    run.add_argument("--lambda-pose", type=float, default=None, help="nats per ms")
    run.add_argument(
        "--budget",
        default=None,
        help="the device's budget for all modules together: ms of compute per s of video, or a share "
        "of the device's time like 50%% (one price on device time, docs/budget.md)",
    )
    run.add_argument(
        "--budget-spend",
        choices=("all", "up-to"),  # heedful.config.BUDGET_SPENDS (not imported: startup time)
        default=None,
        help="all: spend the budget, on the oldest estimates when the scene needs less; up-to: a "
        "ceiling, never priced below the base price (docs/budget.md, default: BudgetSpec's)",
    )
    run.add_argument("--budget-detector", default=None, help="ms per s of video, or a share like 30%%")
    run.add_argument("--budget-pose", default=None, help="ms per s of video, or a share like 30%%")
    run.add_argument("--fps", type=_positive, default=None, help="re-time the source to F frames per second")
    run.add_argument(
        "--realtime",
        action="store_true",
        help="play a file at its own rate, dropping frames it falls behind on",
    )
    run.add_argument(
        "--policy",
        default="heedful",
        help="heedful | heedful-uniform | heedful-paper | heedful-frame | heedful@W | parallel (each module "
        "whenever free) | always (synchronous loop) | interval-N | diff-T | detect-when-lost",
    )
    run.add_argument(
        "--modules",
        default=None,
        help="the modules scheduled, e.g. detector,pose,aruco (default detector,pose; any installed "
        "under the heedful.modules entry points: `heedful modules` lists them, docs/extending.md)",
    )
    run.add_argument("--device", type=_device, default="cpu", help=DEVICE_HELP)
    run.add_argument(
        "--device-model",
        choices=("separate", "shared"),
        default="separate",
        help="how the modules share the machine: separate (side by side, one run in flight per module) "
        "or shared (one run in flight in all, queued: one accelerator)",
    )
    run.add_argument(
        "--hold-ms",
        type=_hold_ms,
        default=0.0,
        help="a frame waits up to this long for the runs it started, so that its results hold "
        "them: fresher boxes and poses for that much more latency; 'frame': up to a frame period, for "
        "the runs expected to land within it (default 0: never; docs/streaming.md)",
    )
    run.add_argument(
        "--conf", type=float, default=None, help="detector score threshold (default: the model's)"
    )
    run.add_argument(
        "--classes", default=None, help="keep these detector classes only, comma-separated (e.g. person,cup)"
    )
    run.add_argument("--video-out", action="store_true", help="write annotated.mp4")
    run.add_argument(
        "--topic",
        default=None,
        help="the image topic of a bag source (.mcap, a ROS 2 bag folder, a ROS 1 .bag; "
        "sensor_msgs/Image or CompressedImage); default: the bag's only image topic",
    )
    run.add_argument(
        "--mcap",
        default=None,
        metavar="FILE",
        help="also record the run as MCAP (images, boxes and keypoints as foxglove.ImageAnnotations, "
        "decisions and latencies as JSON): Foxglove opens it with no setup (docs/interop.md)",
    )
    run.add_argument(
        "--mcap-ros2",
        action="store_true",
        help="write the --mcap file as ROS 2 messages (sensor_msgs, vision_msgs) instead: `ros2 bag` reads it",
    )
    run.add_argument(
        "--rerun", default=None, metavar="FILE", help="also record the run for the Rerun viewer (.rrd)"
    )
    run.add_argument(
        "--rerun-serve",
        action="store_true",
        help="stream the run to Rerun's web viewer on localhost (the address is printed)",
    )
    run.add_argument(
        "--exist-ok",
        action="store_true",
        help="replace an earlier heedful run in --out (only its own files: .heedful.json lists them)",
    )
    run.add_argument(
        "--show",
        action="store_true",
        help="show the annotated frames in a window as they are processed (q stops)",
    )
    run.add_argument("--costs", default=None, help="fixed module costs: detector=17,pose=70 or a JSON file")
    run.add_argument(
        "--log",
        choices=("compact", "full"),
        default="compact",
        help="what each line of frames.jsonl holds: compact (each decision's run and why) or full (its "
        "gain, terms and price, the scene's figures, each track's entropy); docs/output.md",
    )
    run.add_argument(
        "--inject-fault",
        action="append",
        default=None,
        metavar="MODULE:KIND[:RATE[:GARBAGE]]",
        help="make a share of a module's calls fail (repeatable): KIND raise | hang | slow | garbage, "
        "e.g. detector:raise:0.2 or pose:garbage:0.1:nan (docs/reliability.md)",
    )
    run.add_argument("--fault-seed", type=int, default=0, help="seed of --inject-fault (default 0)")
    run.add_argument("--max-frames", type=_count, default=None)
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--objective", default="generic", help=OBJECTIVE_HELP)
    run.add_argument(
        "--relevance-in", default=None, help="JSON-lines file of external relevance, tailed while running"
    )
    run.add_argument(
        "--objectives-dir",
        default=None,
        help="the folder whose objective files --relevance-in may name (default: none; profiles and sentences only)",
    )
    run.set_defaults(func=cmd_run)

    bench = sub.add_parser("bench", help="streaming benchmark of every policy on real clips")
    bench.add_argument("--source", action="append", required=True, help="a clip (repeatable)")
    bench.add_argument("--out", required=True, help="output folder (results.json, results.md, plots)")
    _add_common(bench)
    bench.add_argument("--fps", type=_positive, default=None, help="re-time clips to F frames per second")
    bench.add_argument(
        "--device-model",
        choices=("shared", "separate"),
        default="shared",
        help="the simulated clock's device: shared (runs queue on one device) or separate",
    )
    bench.add_argument(
        "--device",
        type=_device,
        default="cpu",
        help="the trace's modules run on the CPU (GPU costs come from --costs): cpu only",
    )
    bench.add_argument(
        "--costs",
        default=None,
        help="cost profile JSON {detector: ms, pose: ms per crop, loop: ms per frame, flow: ms per box, jitter: cv}, or "
        "'trace' (the trace's measured times); default: heedful's shipped profile (docs/benchmark.md)",
    )
    bench.add_argument(
        "--gt",
        action="append",
        default=None,
        metavar="STEM=MOTDIR",
        help="human labels of a clip: its file stem and a MOTChallenge sequence folder (gt/gt.txt, "
        "seqinfo.ini); repeatable",
    )
    bench.add_argument("--seeds", type=int, default=3, help="cost-jitter seeds per policy (default 3)")
    bench.add_argument(
        "--pose-outputs",
        choices=("model", "trace"),
        default="model",
        help="pose runs in replay: the real pose model on the policy's own crops (default, cached) or "
        "the trace's pose of the best-overlapping crop",
    )
    bench.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes replaying policies side by side (default: one per core; the figures do not "
        "depend on it)",
    )
    bench.add_argument(
        "--hold-ms",
        type=_hold_ms,
        default=0.0,
        help="every policy's frames wait up to this long for the runs they started, as heedful run "
        "--hold-ms (ms, or 'frame'; default 0: never)",
    )
    bench.add_argument("--policies", default=None, help="comma-separated policies (default: all)")
    bench.add_argument("--no-sweeps", action="store_true", help="skip the knob sweeps (curves)")
    bench.add_argument(
        "--cache", default=None, help="trace cache folder (default $HEEDFUL_CACHE or ~/.cache/heedful/traces)"
    )
    bench.add_argument("--max-frames", type=_count, default=None)
    bench.add_argument("--quiet", action="store_true")
    bench.add_argument(
        "--exist-ok",
        action="store_true",
        help="replace an earlier heedful bench in --out (only its own files)",
    )
    bench.add_argument(
        "--live",
        action="store_true",
        help="also run each policy live in real time and report its gap to the simulation (live.md)",
    )
    bench.add_argument("--objective", default="generic", help=OBJECTIVE_HELP)
    bench.add_argument(
        "--streams",
        type=int,
        default=None,
        help="mix the clips into N streams on one device and compare how it is shared (shared arbiter, "
        "independent, round-robin, parallel, interval): the multi-stream comparison only (docs/scale.md)",
    )
    bench.add_argument(
        "--budget",
        default=None,
        help="with --streams: the share of the device all streams get together, like 50%% (default)",
    )
    bench.set_defaults(func=cmd_bench)

    prof = sub.add_parser("profile", help="measure each module's cost on this machine")
    _add_common(prof)
    prof.add_argument("--source", default=None, help="clip to profile on (default: a shared clip)")
    prof.add_argument("--frames", type=int, default=30)
    prof.add_argument(
        "--out", default=None, help="write the profile JSON here (heedful run --costs takes it)"
    )
    prof.add_argument("--device", type=_device, default="cpu", help=DEVICE_HELP)
    prof.set_defaults(func=cmd_profile)

    mods = sub.add_parser("modules", help="list the modules heedful can schedule, with cost estimates")
    _add_common(mods)
    mods.set_defaults(func=cmd_modules)

    ros2 = sub.add_parser(
        "ros2",
        help="heedful as a ROS 2 node: images in, results out (--ros-args -p NAME:=VALUE; "
        "`heedful ros2 --help` lists the parameters; extra ros)",
        add_help=False,
    )
    ros2.set_defaults(func=cmd_ros2)

    from heedful.scale.command import add_parser as add_serve

    add_serve(sub, _add_common)

    trace = sub.add_parser("trace", help="run every module on every frame and store outputs and times")
    trace.add_argument("--source", required=True, help="video file (or camera index / stream URL)")
    trace.add_argument("--out", required=True, help="trace folder (meta.json + arrays.npz)")
    trace.add_argument("--fps", type=_positive, default=None, help="re-time the clip to F frames per second")
    _add_common(trace)
    trace.add_argument("--max-frames", type=_count, default=None)
    trace.add_argument("--quiet", action="store_true", help="no progress bar")
    trace.add_argument("--exist-ok", action="store_true", help="replace a trace already in --out")
    trace.set_defaults(func=cmd_trace)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("GLOG_minloglevel", "2")  # MediaPipe's C++ logging
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["ros2"]:  # ROS's own arguments (--ros-args -p name:=value) are not argparse's
        args = argparse.Namespace(func=cmd_ros2, ros_args=argv[1:], verbose="--verbose" in argv[1:])
    else:
        args = build_parser().parse_args(argv)
    if getattr(args, "verbose", False):
        return _guarded(args)
    from heedful.native_logs import NativeLogFilter

    with NativeLogFilter():  # MediaPipe's and TFLite's native log lines, unless --verbose
        return _guarded(args)


def _anticipated() -> tuple[type[BaseException], ...]:
    """The failures a user's input or machine causes: a message and exit 2, no traceback."""
    import json as _json
    import tomllib

    from heedful.bench.trace_io import TraceError
    from heedful.config import ConfigError
    from heedful.interop import MissingExtra
    from heedful.io.frame_source import SourceError

    return (
        ConfigError, SourceError, MissingExtra, TraceError, ValueError, FileNotFoundError, PermissionError,
        IsADirectoryError, NotADirectoryError, UnicodeError, tomllib.TOMLDecodeError, _json.JSONDecodeError,
    )  # fmt: skip


def _guarded(args: argparse.Namespace) -> int:
    """One error boundary per command: an anticipated failure ends with one message and exit 2; a
    full disk says so; anything unexpected with a short message, the traceback written to a file
    (inside --out when it exists), exit 1."""
    import errno

    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("heedful: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            print(f"heedful: no space left on the device writing {exc.filename or 'the outputs'}: free some space or "
                  "give another --out (what was written before is kept)", file=sys.stderr)  # fmt: skip
            return 2
        if isinstance(exc, _anticipated()):
            print(f"heedful: {exc}", file=sys.stderr)
            return 2
        return _unexpected(args, exc)


def _unexpected(args: argparse.Namespace, exc: BaseException) -> int:
    import tempfile
    import traceback

    text = "".join(traceback.format_exception(exc))
    out = Path(getattr(args, "out", "") or "")
    target = out / "error.log" if getattr(args, "out", None) and out.is_dir() else None
    try:
        if target is None:
            fd, name = tempfile.mkstemp(prefix="heedful-error-", suffix=".log")
            os.close(fd)
            target = Path(name)
        target.write_text(text)
        where = f"the full traceback is in {target}"
    except OSError:
        where = "the traceback could not be written: run again with --verbose"
        print(text, file=sys.stderr)
    print(
        f"heedful: unexpected error: {type(exc).__name__}: {exc}; {where} (please report it)", file=sys.stderr
    )
    return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
