#!/usr/bin/env bash
# Set-up, then the main job on the demo clip: outputs in out/bikes/ (annotated.mp4, frames.jsonl, summary.json).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/heedful run --source data/bikes.mp4 --out out/bikes --video-out
