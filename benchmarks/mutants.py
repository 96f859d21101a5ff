"""A mutation check of the policy, the scheduler, the rewards, the tracker, the metrics and the
output folders: each mutant is one small change of the code that a test should notice; it is
applied to a copy of ``src/``, the tests that cover that code run against the copy, and the mutant
is *killed* when they fail, *survives* when they pass (docs/mutants.md).

    python benchmarks/mutants.py [--only NAME,...] [--out docs]

The mutants are this file's own (:data:`MUTANTS`: at most 40, each a unique string replacement);
a survivor is a gap in the tests, to be closed by a test that fails on it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str  # under src/heedful
    old: str
    new: str
    tests: tuple[str, ...]  # the test files (or nodes) that cover the code


POLICY_TESTS = ("tests/test_policy.py", "tests/test_pipeline.py")
REWARD_TESTS = ("tests/rewards", "tests/test_policy.py")
MUTANTS = [
    Mutant(
        "decide ignores G1",
        "scheduler.py",
        "return bool(g1 or reward > 0)",
        "return bool(reward > 0)",
        ("tests/test_scheduler.py", *POLICY_TESTS),
    ),
    Mutant(
        "decide runs at zero reward",
        "scheduler.py",
        "return bool(g1 or reward > 0)",
        "return bool(g1 or reward >= 0)",
        ("tests/test_scheduler.py", *POLICY_TESTS),
    ),
    Mutant(
        "per-target selection inverted",
        "scheduler.py",
        "return np.asarray(g1, bool) | (rewards > 0)",
        "return np.asarray(g1, bool) | (rewards < 0)",
        ("tests/test_scheduler.py", *POLICY_TESTS),
    ),
    Mutant(
        "budget controller sign flipped",
        "scheduler.py",
        "log_lam = np.log(self.lam) + self.gain_per_s * dt * error",
        "log_lam = np.log(self.lam) - self.gain_per_s * dt * error",
        ("tests/test_scheduler.py", "tests/test_pipeline.py"),
    ),
    Mutant(
        "budget prior: the first frame's rate",
        "scheduler.py",
        "            self.rate = self.target_ms_per_s\n",
        "            self.rate = inst\n",
        ("tests/test_scheduler.py", "tests/test_pipeline.py"),
    ),
    Mutant(
        "pose staleness never fires",
        "policy.py",
        "return (slots >= 0) & ~running & (age > limit)",
        "return (slots >= 0) & ~running & (age > 1e9)",
        POLICY_TESTS,
    ),
    Mutant(
        "detector staleness never fires",
        "policy.py",
        "and ctx.t - started > limit:",
        "and ctx.t - started > 1e9:",
        POLICY_TESTS,
    ),
    Mutant(
        "people never posed do not go first",
        "policy.py",
        "return np.where(new, 4e6, np.where(stale, 2e6 + np.minimum(age, 1e6), per_ms))",
        "return np.where(new, -4e6, np.where(stale, 2e6 + np.minimum(age, 1e6), per_ms))",
        POLICY_TESTS,
    ),
    Mutant(
        "a pose run may hold no crop",
        "policy.py",
        "return max(int(frames * period_ms // max(crop_ms, 1e-9)), 1)",
        "return max(int(frames * period_ms // max(crop_ms, 1e-9)), 0)",
        POLICY_TESTS,
    ),
    Mutant(
        "pose credit not shared between people",
        "policy.py",
        'share = 1.0 / max(len(pipe.person_index()), 1) if cfg.credit_share == "metric" else 1.0',
        "share = 1.0",
        POLICY_TESTS,
    ),
    Mutant(
        "the held frames never restart",
        "policy.py",
        "        self._held_frames = 0  # the held estimates start again from here\n",
        "",
        POLICY_TESTS,
    ),
    Mutant(
        "budget age floor dropped",
        "policy.py",
        'terms["age"] = max(floor - gain, 0.0)',
        'terms["age"] = 0.0',
        POLICY_TESTS,
    ),
    Mutant(
        "held value without its horizon",
        "rewards/accuracy.py",
        "return max(float(horizon), 1.0) * max(loss_now, 0.0)",
        "return max(loss_now, 0.0)",
        REWARD_TESTS,
    ),
    Mutant(
        "metric shares all one",
        "rewards/accuracy.py",
        "return 1.0 / (counts[inverse] * len(counts))",
        "return np.ones(len(cls))",
        REWARD_TESTS,
    ),
    Mutant(
        "pose loss reversed",
        "rewards/accuracy.py",
        "return np.maximum(fresh - held, 0.0)",
        "return np.maximum(held - fresh, 0.0)",
        REWARD_TESTS,
    ),
    Mutant(
        "run gap never learns",
        "rewards/learned.py",
        "self.frames = gap if self.frames is None else self.frames + self.weight * (gap - self.frames)",
        "self.frames = gap if self.frames is None else self.frames",
        ("tests/rewards", *POLICY_TESTS),
    ),
    Mutant(
        "tracker never matches",
        "tracking/tracker.py",
        "keep = iou[rows, cols] >= p.match_iou",
        "keep = iou[rows, cols] > 1.0",
        ("tests/tracking", "tests/test_pipeline.py"),
    ),
    Mutant(
        "tracks live one miss longer",
        "tracking/tracker.py",
        "dead = self.misses >= p.max_misses",
        "dead = self.misses > p.max_misses",
        ("tests/tracking", "tests/test_pipeline.py"),
    ),
    Mutant(
        "frontier verdict tolerance ignored",
        "bench/frontier.py",
        "if tol is not None and abs(delta) <= tol:",
        "if tol is not None and abs(delta) < 0:",
        ("tests/bench",),
    ),
    Mutant(
        "inverted boxes scored as they are",
        "bench/scoring.py",
        "out[:, 2:] = np.maximum(out[:, 2:], out[:, :2])",
        "pass",
        ("tests/bench",),
    ),
    Mutant(
        "output folder: foreign files taken as heedful's",
        "io/outdir.py",
        "return name == MANIFEST or any(fnmatch.fnmatchcase(name, p) for p in patterns)",
        "return True",
        ("tests/test_output_folders.py",),
    ),
    Mutant(
        "output folder: an earlier run replaced without --exist-ok",
        "io/outdir.py",
        "if earlier and not exist_ok:",
        "if False:",
        ("tests/test_output_folders.py",),
    ),
    Mutant(
        "late detection not predicted to now",
        "pipeline.py",
        "                tr.predict(late, *self.config.motion.scales(moving, late))\n",
        "",
        ("tests/runtime/test_replay.py", "tests/test_pipeline.py"),
    ),
    Mutant(
        "poses never measured",
        "pipeline.py",
        '"measured": not bool(self.poses.estimated[i]),',
        '"measured": False,',
        ("tests/runtime/test_replay.py", "tests/test_pipeline.py"),
    ),
    Mutant(
        "empty poses written",
        "pipeline.py",
        "seen = (self.poses.confidence > KEYPOINT_MIN_CONF).any(axis=1)",
        "seen = np.ones(len(self.poses), bool)",
        ("tests/test_pipeline.py", "tests/runtime/test_replay.py", "tests/test_api.py"),
    ),
    Mutant(
        "budget share above the device",
        "config.py",
        "if self.share is not None and not 0 < self.share <= 1:",
        "if self.share is not None and not 0 < self.share:",
        ("tests/test_config.py",),
    ),
    Mutant(
        "config aliases accepted",
        "config.py",
        'if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None):',
        "if False:",
        ("tests/test_config.py", "tests/test_error_boundary.py"),
    ),
    Mutant(
        "guard keeps NaN boxes",
        "modules/validate.py",
        "finite = np.isfinite(xyxy).all(axis=1) & np.isfinite(score) & np.isfinite(class_id)",
        "finite = np.ones(len(xyxy), bool)",
        ("tests/modules/test_validate.py", "tests/modules/test_guard.py"),
    ),
]


def run_mutant(m: Mutant, workdir: Path) -> dict:
    """Apply ``m`` to a fresh copy of src/ and run its tests against it."""
    src = workdir / "src"
    if src.exists():
        shutil.rmtree(src)
    shutil.copytree(REPO / "src", src)
    target = src / "heedful" / m.path
    text = target.read_text()
    if text.count(m.old) != 1:
        return {
            "name": m.name,
            "status": "not applied",
            "why": f"{m.old!r} occurs {text.count(m.old)} times in {m.path}",
        }
    target.write_text(text.replace(m.old, m.new))
    env = {**os.environ, "PYTHONPATH": str(src), "PYTHONDONTWRITEBYTECODE": "1"}
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *m.tests],
        cwd=REPO, env=env, capture_output=True, text=True,
    )  # fmt: skip
    failed = [line for line in done.stdout.splitlines() if line.startswith("FAILED")]
    return {
        "name": m.name,
        "path": m.path,
        "status": "killed" if done.returncode != 0 else "survived",
        "by": failed[0].removeprefix("FAILED ").split(" - ")[0] if failed else None,
        "tests": list(m.tests),
        "seconds": round(time.perf_counter() - start, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default=None, help="comma-separated mutant names")
    ap.add_argument("--out", default=None, help="write mutants.json and mutants.md here")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if args.only is None or m.name in args.only.split(",")]
    assert len(MUTANTS) <= 40
    rows = []
    with tempfile.TemporaryDirectory(prefix="heedful-mutants-") as tmp:
        for m in chosen:
            row = run_mutant(m, Path(tmp))
            rows.append(row)
            print(f"{row['status']:11s} {m.name}  ({row.get('by') or row.get('why') or ''})", flush=True)
    killed = sum(r["status"] == "killed" for r in rows)
    print(f"{killed} of {len(rows)} killed")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "mutants.json").write_text(json.dumps(rows, indent=1) + "\n")
        lines = [
            "# Mutation check",
            "",
            "`python benchmarks/mutants.py --out docs`: each mutant is one small change of heedful's code",
            "(`benchmarks/mutants.py: MUTANTS`), applied to a copy of `src/`; the tests that cover that",
            "code run against the copy (`pytest -x`). Killed: a test failed (the first named);",
            f"survived: none did. {killed} of {len(rows)} killed.",
            "",
            "| mutant | file | status | killed by | s |",
            "|---|---|---|---|---:|",
        ]
        for r in rows:
            lines.append(
                f"| {r['name']} | `{r.get('path', '')}` | {r['status']} | {r.get('by') or r.get('why') or '-'} | {r.get('seconds', '')} |"
            )
        (out / "mutants.md").write_text("\n".join(lines) + "\n")
    return 0 if killed == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
