#!/usr/bin/env bash
# The preview page in a real browser: starts `pinhole run` with two cameras on the bundled 720p
# recording (front with its own JPEG stream, side without, so the view encodes its previews)
# and [metrics] on a free loopback port, takes raw frames of each with examples/dump_frames,
# starts Debian's headless Chromium with a DevTools port, and runs tools/preview/check_page.py.
#
# Needs chromium (`apt-get install chromium`) and python3 with websockets, Pillow and numpy;
# installs nothing itself. PINHOLE_BIN / PINHOLE_DUMP_FRAMES / CHROMIUM override the binaries.
set -euo pipefail
cd "$(dirname "$0")/../.."
repo=$PWD
bin=${PINHOLE_BIN:-$repo/target/debug/pinhole}
dump=${PINHOLE_DUMP_FRAMES:-$repo/target/debug/examples/dump_frames}
chromium=${CHROMIUM:-$(command -v chromium || true)}
for f in "$bin" "$dump"; do
    [[ -x $f ]] || { echo "$f missing: cargo build --bin pinhole --example dump_frames" >&2; exit 1; }
done
[[ -n $chromium ]] || { echo "no chromium: apt-get install chromium" >&2; exit 1; }

work=$(mktemp -d)
daemon= browser=
cleanup() {
    for p in $browser $daemon; do kill "$p" 2>/dev/null || true; wait "$p" 2>/dev/null || true; done
    rm -rf "$work"
}
trap cleanup EXIT

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
port=$(free_port)
devtools=$(free_port)
mkdir -m 0700 "$work/ipc"
export PINHOLE_IPC_ROOT=$work/ipc PINHOLE_RUNTIME_DIR=$work/run
cat >"$work/daemon.toml" <<TOML
[source]
path = "$repo/recordings/synth-720p-rggb12"
pacing = "fixed"
rate = 10.0
loop = true

[publish]
enabled = true

[metrics]
listen = "127.0.0.1:$port"

[[camera]]
name = "front"
[camera.output]
encode = "jpeg"

[[camera]]
name = "side"
TOML
"$bin" run --config "$work/daemon.toml" >"$work/daemon.log" 2>&1 &
daemon=$!
for _ in $(seq 150); do
    grep -q 'ready' "$work/daemon.log" && break
    kill -0 "$daemon" 2>/dev/null || { cat "$work/daemon.log"; exit 1; }
    sleep 0.2
done
for cam in front side; do "$dump" "$cam" 10 "$work/raw/$cam" >/dev/null; done

"$chromium" --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --user-data-dir="$work/profile" --remote-debugging-port="$devtools" about:blank \
    >"$work/chromium.log" 2>&1 &
browser=$!

mkdir -p "${PREVIEW_SHOTS:-$work/shots}"
status=0
python3 tools/preview/check_page.py --port "$port" --devtools-port "$devtools" \
    --camera front --camera side --raw "$work/raw" --pid "$daemon" \
    --out "${PREVIEW_SHOTS:-$work/shots}" "$@" || status=$?
if [[ $status != 0 ]]; then
    echo "--- daemon log"
    tail -n 40 "$work/daemon.log"
fi
exit $status
