"""``heedful serve``: streams on Ray, and the client calls to a running serve (docs/scale.md)."""

from __future__ import annotations

import argparse
import json
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any


def add_parser(sub: Any, add_common: Any) -> None:
    serve = sub.add_parser(
        "serve",
        help="streams on Ray: an actor per stream, one arbiter per device, state over HTTP (extra ray)",
        description="Start streams on Ray (--source ... --out DIR), or talk to a running serve "
        "(--status, --add SOURCE, --remove NAME). docs/scale.md",
    )
    serve.add_argument("--source", action="append", default=[], help="a stream's source (repeatable)")
    serve.add_argument("--out", default=None, help="output folder: a folder per stream, streams.json")
    add_common(serve)
    serve.add_argument("--policy", default="heedful")
    serve.add_argument(
        "--budget", default=None, help="the device's total budget: ms per s, or a share like 50%%"
    )
    serve.add_argument("--realtime", action="store_true", help="play files at their own rate (as cameras)")
    serve.add_argument("--fps", type=float, default=None)
    serve.add_argument("--max-frames", type=int, default=None)
    serve.add_argument("--device", default="cpu", help="the modules' accelerator: cpu, cuda[:N], ...")
    serve.add_argument("--device-model", choices=("separate", "shared"), default="shared")
    serve.add_argument("--objective", default="generic")
    serve.add_argument("--log", choices=("compact", "full"), default="compact")
    serve.add_argument("--exist-ok", action="store_true")
    serve.add_argument(
        "--address", default=None, help="join this Ray cluster (e.g. auto); default: a local Ray"
    )
    serve.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all)")
    serve.add_argument(
        "--model-actors", action="store_true", help="one model-worker actor per module, shared"
    )
    serve.add_argument("--num-gpus", type=float, default=0.0, help="GPUs per model-worker actor")
    serve.add_argument(
        "--host", default="127.0.0.1", help="the HTTP endpoint's host (default localhost only)"
    )
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--keep-serving", action="store_true", help="keep serving when every stream has ended")
    serve.add_argument("--status", action="store_true", help="print a running serve's state")
    serve.add_argument("--add", default=None, metavar="SOURCE", help="add a stream to a running serve")
    serve.add_argument("--remove", default=None, metavar="NAME", help="stop and remove a stream")
    serve.add_argument(
        "--url", default=None, help="a running serve's endpoint (default http://HOST:PORT/heedful)"
    )
    serve.set_defaults(func=cmd_serve)


def _url(args: argparse.Namespace) -> str:
    from heedful.scale.serve import ROUTE

    return args.url or f"http://{args.host}:{args.port}{ROUTE}"


def _call(url: str, method: str = "GET", body: dict | None = None) -> Any:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=60) as resp:
            return json.loads(resp.read())
    except urllib.error.HTTPError as exc:
        detail = json.loads(exc.read() or b"{}").get("error", exc.reason)
        raise ValueError(f"{method} {url}: {detail}") from None
    except (urllib.error.URLError, ConnectionError) as exc:
        raise ValueError(
            f"no heedful serve answers at {url} ({exc}): start one with heedful serve --source ... --out DIR"
        ) from None


def print_state(state: dict) -> None:
    device = state.get("device") or {}
    price = device.get("price")
    print(
        f"device: budget {device.get('budget_ms_per_s') or '-'} ms/s, price {price:.3g}"
        if price
        else "device: no budget"
    )
    for name, s in state.get("streams", {}).items():
        lat = s.get("latency_ms_p95", s.get("latency_ms_p95_recent"))
        runs = ", ".join(f"{k} {v}" for k, v in (s.get("runs") or {}).items())
        extra = f"; {s['error']}" if s.get("error") else ""
        lat_text = f"{lat:.0f} ms" if lat is not None else "-"
        print(f"{name}: {s['status']}, {s['frames']} frames, p95 {lat_text}; ran {runs or 'nothing'}{extra}")


def cmd_serve(args: argparse.Namespace) -> int:
    clients = [
        flag for flag, on in (("--status", args.status), ("--add", args.add), ("--remove", args.remove)) if on
    ]
    if len(clients) > 1:
        print(f"heedful: {' and '.join(clients)}: one call at a time", file=sys.stderr)
        return 2
    try:
        if args.status:
            print_state(_call(_url(args)))
            return 0
        if args.add:
            print(f"heedful: added stream {_call(_url(args), 'POST', {'source': args.add})['added']}")
            return 0
        if args.remove:
            removed = _call(f"{_url(args)}/{args.remove}", "DELETE")["removed"]
            print(f"heedful: removed {removed['name']} after {removed['frames']} frames")
            return 0
    except ValueError as exc:
        print(f"heedful: {exc}", file=sys.stderr)
        return 2
    return _serve(args)


def _serve(args: argparse.Namespace) -> int:
    from heedful.io.outdir import claim
    from heedful.io.sinks import write_json_atomic
    from heedful.scale import init, ray
    from heedful.scale.serve import StreamSpec, start, stop

    ray()  # the extra installed, before anything is written
    if not args.out:
        print(
            "heedful: serve needs --out DIR (a folder per stream), or --status / --add / --remove",
            file=sys.stderr,
        )
        return 2
    budget = None
    if args.budget is not None:
        from heedful.cli import _budget

        spec = _budget(args.budget, "--budget")
        budget = spec.get("ms_per_s") or 1000.0 * spec["share"]
    from heedful.config import STREAM_MAX_OVERDUE

    out = claim(args.out, "streams", args.exist_ok)
    config: dict = {"max_overdue": STREAM_MAX_OVERDUE}  # a floor per stream (docs/scale.md)
    if budget is not None:
        config["budget"] = {"device": {"ms_per_s": budget}}
    # on a local Ray every stream's actor shares this machine's cores: the models get what the
    # streams' loops leave (docs/scale.md); on a cluster the placement is Ray's, the threads the
    # modules' own
    from heedful.runtime.streams import model_threads

    threads = model_threads(len(args.source), args.device) if args.address is None else None
    defaults = StreamSpec(
        source="", out=str(out), detector=args.detector, pose=args.pose, models_dir=args.models_dir,
        device=args.device, policy=args.policy, config=config, objective=args.objective, realtime=args.realtime,
        fps=args.fps, device_model=args.device_model, max_frames=args.max_frames, log=args.log, threads=threads,
    )  # fmt: skip
    rt = init(args.address, args.num_cpus)
    try:
        registry = start(
            defaults, args.source, budget_ms_per_s=budget, port=args.port, host=args.host,
            model_actors=args.model_actors, num_gpus=args.num_gpus,
        )  # fmt: skip
    except Exception as exc:  # a source that does not open, a module that does not build, a port taken
        print(f"heedful: serve did not start: {_cause(exc)}", file=sys.stderr)
        from ray import serve

        serve.shutdown()
        rt.shutdown()
        return 2
    print(f"heedful: serving {len(args.source)} streams; state at {_url(args)} (heedful serve --status)")
    try:
        while args.keep_serving or not rt.get(registry.all_done.remote()):
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("heedful: stopping every stream", file=sys.stderr)
    state = stop(registry)
    write_json_atomic(Path(out) / "streams.json", state)
    print_state(state)
    return 0


def _cause(exc: BaseException) -> str:
    """The user's error inside a Ray error (a task's or an actor's): its last line."""
    cause = getattr(exc, "cause", None) or exc
    lines = [line for line in str(cause).strip().splitlines() if line.strip()]
    return lines[-1] if lines else type(cause).__name__
