#!/usr/bin/env bash
# Our matcher (C4 ZNCC, 7x7, left-right validation, sub-pixel, one thread) against
# OpenCV's StereoBM (SAD, 7x7, one thread) on identical 256x256 inputs, same machine,
# same run. Prints both medians and the ratio at 16 and 32 disparities (StereoBM needs a
# multiple of 16), and ours at 20 against StereoBM at 32 and 16.
#
# opencv-python-headless is installed in a venv OUTSIDE the repository
# (default ~/.cache/vap/opencv-venv; override with VAP_OPENCV_VENV).
# Usage: scripts/stereo-vs-opencv/run.sh [SIZE] [RUNS]     e.g. 256x256 200
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
size="${1:-256x256}"
runs="${2:-200}"
venv="${VAP_OPENCV_VENV:-$HOME/.cache/vap/opencv-venv}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

if [ ! -x "$venv/bin/python" ]; then
    echo "creating the venv $venv (outside the repository)" >&2
    python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c "import cv2, numpy" 2>/dev/null; then
    echo "installing opencv-python-headless and numpy into $venv" >&2
    "$venv/bin/pip" install --quiet --disable-pip-version-check opencv-python-headless numpy
fi

export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$repo/target}"
echo "building vap (release)" >&2
cargo build --quiet --release -p vap --manifest-path "$repo/Cargo.toml"
vap="$CARGO_TARGET_DIR/release/vap"

# The generated textured pair, written once: both matchers read the same PNGs.
"$vap" stereo bench --size "$size" --disparities 32 --runs 1 --warmup 0 --save-pair "$work" >/dev/null 2>&1

ours() { # disparities -> median ms, in-process timing of match_pair on the PNG pair
    "$vap" stereo bench --images "$work/left.png" "$work/right.png" --disparities "$1" \
        --window 7 --criterion c4 --threads 1 --runs "$runs" --warmup 10 2>/dev/null | tail -n 1
}
o16="$(ours 16)"; o20="$(ours 20)"; o32="$(ours 32)"
"$venv/bin/python" "$here/compare.py" "$work/left.png" "$work/right.png" "$runs" "$o16" "$o20" "$o32"
