#!/usr/bin/env bash
# Regenerates the shipped sample: 120 frames of the synthetic walking scene at 160x120, seed 0.
# Same seed -> byte-identical files on the same platform.
set -euo pipefail
cd "$(dirname "$0")"
akfs-log synth walking_160x120 --scene walking --frames 120 --size 160x120 --seed 0 --force --quiet
du -sh walking_160x120
