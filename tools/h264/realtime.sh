#!/usr/bin/env bash
# Does a camera keep up with develop + undistort + H.264 on this machine? Runs `pinhole run`
# (built with --features h264) on a bundled recording at a fixed rate with
# output.encode = "h264" for SECONDS, a private PINHOLE_IPC_ROOT, then prints the daemon's own
# account: frames published by the ISP and access units encoded and skipped by the encoder
# thread (skipped = it fell behind). No thresholds; the numbers are the result.
#
# tools/h264/realtime.sh [RECORDING [RATE [SECONDS [COMPLEXITY]]]]
#   defaults: recordings/synth-1080p-bggr10 30 20 low
set -euo pipefail
cd "$(dirname "$0")/../.."
rec=$(realpath "${1:-recordings/synth-1080p-bggr10}")
rate=${2:-30}
seconds=${3:-20}
complexity=${4:-low}
bin=${PINHOLE_BIN:-target/debug/pinhole}
work=$(mktemp -d /tmp/pinhole-h264-rt.XXXXXX)
trap 'rm -rf "$work"' EXIT
mkdir -m 0700 "$work/ipc"
cat >"$work/daemon.toml" <<TOML
[source]
path = "$rec"
pacing = "fixed"
rate = $rate.0
loop = true

[output]
encode = "h264"
h264_complexity = "$complexity"

[publish]
enabled = true
camera = "rt"
TOML
PINHOLE_IPC_ROOT="$work/ipc" "$bin" run --config "$work/daemon.toml" >"$work/log" 2>&1 &
pid=$!
sleep "$seconds"
kill -TERM "$pid"
wait "$pid" || true
grep -E "encoder:|frames|published" "$work/log" | tail -5
