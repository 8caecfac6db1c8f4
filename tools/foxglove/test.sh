#!/usr/bin/env bash
# The live Foxglove view end to end: starts `pinhole run` on the bundled 720p recording with a
# private IPC root, [foxglove] on a free loopback port and a JPEG stream, takes raw frames with
# examples/dump_frames for the PSNR check, and runs tools/foxglove/test_ws.py against it.
#
# Needs python3 with websockets, Pillow and numpy (`python3 -m pip install websockets pillow
# numpy`); installs nothing itself. PINHOLE_BIN / PINHOLE_DUMP_FRAMES override the binaries
# (default target/debug/, built by `cargo build --bin pinhole --example dump_frames`).
set -euo pipefail
cd "$(dirname "$0")/../.."
repo=$PWD
bin=${PINHOLE_BIN:-$repo/target/debug/pinhole}
dump=${PINHOLE_DUMP_FRAMES:-$repo/target/debug/examples/dump_frames}
for f in "$bin" "$dump"; do
    [[ -x $f ]] || { echo "$f missing: cargo build --bin pinhole --example dump_frames" >&2; exit 1; }
done

work=$(mktemp -d)
daemon=
cleanup() {
    if [[ -n $daemon ]]; then kill "$daemon" 2>/dev/null || true; wait "$daemon" 2>/dev/null || true; fi
    rm -rf "$work"
}
trap cleanup EXIT

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
port=$(free_port)
mkdir -m 0700 "$work/ipc"
export PINHOLE_IPC_ROOT=$work/ipc PINHOLE_RUNTIME_DIR=$work/run
cat >"$work/daemon.toml" <<EOF
[source]
path = "$repo/recordings/synth-720p-rggb12"
pacing = "fixed"
rate = ${FOXGLOVE_TEST_RATE:-15.0}
loop = true

[output]
encode = "jpeg"

[publish]
enabled = true
camera = "front"

[foxglove]
listen = "127.0.0.1:$port"
EOF
"$bin" run --config "$work/daemon.toml" >"$work/daemon.log" 2>&1 &
daemon=$!
for _ in $(seq 100); do
    grep -q 'ready' "$work/daemon.log" && break
    kill -0 "$daemon" 2>/dev/null || { cat "$work/daemon.log"; exit 1; }
    sleep 0.2
done
grep -q 'Foxglove view on ws://' "$work/daemon.log" || { cat "$work/daemon.log"; exit 1; }

"$dump" front 20 "$work/raw" >/dev/null
status=0
python3 tools/foxglove/test_ws.py --url "ws://127.0.0.1:$port" --camera front --pid "$daemon" \
    --raw-dir "$work/raw" "$@" || status=$?
if [[ $status != 0 ]]; then
    echo "--- daemon log"
    tail -n 40 "$work/daemon.log"
fi
exit $status
