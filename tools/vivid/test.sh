#!/usr/bin/env bash
# pinhole's live-capture tests against the kernel's vivid driver, in the VM (run by .ci/run,
# runnable by hand from the repo root). Two VM runs:
#   1. tests/vivid.rs, built with --features full: Bayer orders and depths on single- and
#      multi-planar nodes, grey, timestamps and drops against the driver's own numbers,
#      controls, disconnect/fatal error/unbind, a stalled stream restarted by its source;
#      then tests/vivid_alloc.rs: allocations in the steady state of a graph on the live source;
#   2. the command line as a user runs it: `cameras --devices`, `record` then `replay` of the
#      recording, `run` on RAW and on YUYV/NV12 cameras with `subscribe` reading the frames.
# Exit status 0 when every check passed.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
cd "$repo"

# shellcheck source=checks.sh
. "$here/checks.sh"

echo "== building with --features full"
cargo build --features full --bin pinhole
test_bin=$(test_binary vivid)
alloc_bin=$(test_binary vivid_alloc)

"$here/prepare.sh" -q

echo "== run 1: tests/vivid.rs in the VM"
status=0
"$here/run.sh" --timeout 600 --bin "$test_bin" -- \
    "PINHOLE_VIVID=1 $(basename "$test_bin") --test-threads=1 --nocapture" || status=$?
if [[ $status == 0 ]]; then ok "tests/vivid.rs passed in the VM"; else bad "tests/vivid.rs: exit status $status"; fi

echo "== run 1b: tests/vivid_alloc.rs in the VM (allocations on the live source)"
status=0
"$here/run.sh" --timeout 300 --bin "$alloc_bin" -- \
    "PINHOLE_VIVID=1 $(basename "$alloc_bin")" | tee target/vivid-alloc.txt || status=$?
if [[ $status == 0 ]] && grep -q 'live_v4l2_source_does_not_allocate ... ok' target/vivid-alloc.txt; then
    ok "tests/vivid_alloc.rs: $(grep 'allocations in' target/vivid-alloc.txt)"
else
    bad "tests/vivid_alloc.rs: exit status $status: $(tail -n 5 target/vivid-alloc.txt)"
fi

echo "== run 2: the command line in the VM"
work=$repo/target/vivid-cli
rm -rf "$work"
mkdir -p "$work"
cat >"$work/raw.toml" <<TOML
# A raw Bayer sensor (vivid's single-planar node, found by its stable id).
[source.v4l2]
id = "platform:vivid-000/vivid-000-vid-cap"
format = "RG10"
size = "320x180"
fps = 15
controls = { osd_text_mode = "None" }
[isp]
white_balance = "none"
[isp.undistort]
enabled = false
[publish]
enabled = true
camera = "raw"
TOML
sed -e 's/vivid-000/vivid-001/g' -e 's/"RG10"/"YUYV"/' -e 's/camera = "raw"/camera = "yuyv"/' \
    "$work/raw.toml" >"$work/yuyv.toml"
sed -e 's/"RG10"/"NV12"/' -e 's/camera = "raw"/camera = "nv12"/' "$work/raw.toml" >"$work/nv12.toml"

cat >"$work/guest.sh" <<GUEST
set -u
w=$work
cd \$w
pinhole cameras --devices >devices.txt 2>&1; echo \$? >devices.rc
# vivid's on-screen text would cover the bars the DNG check looks for (the setting stays).
v4l2-ctl -d /dev/video0 -c osd_text_mode=2
pinhole record --device /dev/video0 --format RG12 --size 320x180 --fps 15 --frames 20 -o rec >record.txt 2>&1; echo \$? >record.rc
pinhole replay rec --json >replay.json 2>replay.err; echo \$? >replay.rc
# A disk that fills mid-recording: a 600 KiB tmpfs holds a handful of frames.
mkdir -p /tmp/small && mount -t tmpfs -o size=600k tmpfs /tmp/small
pinhole record --device /dev/video0 --format RG12 --size 320x180 --fps 15 --frames 100 -o /tmp/small/rec >full-record.txt 2>&1; echo \$? >full-record.rc
pinhole replay /tmp/small/rec --json >full-replay.json 2>full-replay.err; echo \$? >full-replay.rc
ls -a /tmp/small/rec >full-ls.txt 2>&1
# Reload: controls changed in the config and SIGHUP apply without restarting the stream; a
# config that does not parse is refused and the running one kept.
cp raw.toml reload.toml
sed -i 's/camera = "raw"/camera = "reload"/' reload.toml
pinhole run --config reload.toml --frames 120 >run-reload.txt 2>&1 &
pid=\$!
sleep 3
sed -i 's/controls = { osd_text_mode = "None" }/controls = { osd_text_mode = "None", brightness = 50 }/' reload.toml
kill -HUP \$pid
sleep 1
v4l2-ctl -d /dev/video0 -C brightness >reload-brightness.txt 2>&1
echo 'this is = not toml [' >>reload.toml
kill -HUP \$pid
sleep 1
wait \$pid; echo \$? >reload.rc
# A reload that needs a new stream on the same device: a format vivid does not have is
# refused by \`pinhole reload\` (exit status non-zero) and the camera goes on with its running
# config; a format it has is applied on a new stream.
cp raw.toml stream.toml
sed -i 's/camera = "raw"/camera = "stream"/' stream.toml
pinhole run --config stream.toml --frames 600 >run-stream.txt 2>&1 &
pid=\$!
sleep 3
sed -i 's/format = "RG10"/format = "MJPG"/' stream.toml
pinhole reload --pid \$pid >reload-bad.txt 2>&1; echo \$? >reload-bad.rc
pinhole subscribe stream --count 3 --save sub-stream-old >sub-stream-old.txt 2>&1; echo \$? >sub-stream-old.rc
sed -i 's/format = "MJPG"/format = "RG12"/' stream.toml
pinhole reload --pid \$pid >reload-good.txt 2>&1; echo \$? >reload-good.rc
pinhole subscribe stream --count 3 --save sub-stream-new >sub-stream-new.txt 2>&1; echo \$? >sub-stream-new.rc
kill \$pid; wait \$pid
for cam in raw yuyv nv12; do
    pinhole run --config \$cam.toml --frames 150 >run-\$cam.txt 2>&1 &
    sleep 4
    pinhole subscribe \$cam --count 5 --save sub-\$cam >sub-\$cam.txt 2>&1; echo \$? >sub-\$cam.rc
    wait
done
GUEST
status=0
"$here/run.sh" --timeout 600 --bin target/debug/pinhole -- sh "$work/guest.sh" || status=$?
[[ $status == 0 ]] || bad "the command-line run: exit status $status"

rc() { cat "$work/$1.rc" 2>/dev/null || echo missing; }
if [[ $(rc devices) == 0 ]] && grep -q 'platform:vivid-001/vivid-001-vid-cap' "$work/devices.txt" &&
    grep -q 'multi-planar' "$work/devices.txt" && grep -q 'test_pattern' "$work/devices.txt"; then
    ok "cameras --devices lists both nodes with stable ids, planes and controls"
else
    bad "cameras --devices: $(head -c 400 "$work/devices.txt" 2>/dev/null)"
fi
frames=$(ls "$work"/rec/frame_*.dng 2>/dev/null | wc -l)
if [[ $(rc record) == 0 && $frames == 20 ]] && grep -q 'sequence' "$work/rec/recording.toml"; then
    ok "record wrote 20 DNG frames with driver sequences: $(tail -n 1 "$work/record.txt")"
else
    bad "record: rc $(rc record), $frames frames: $(cat "$work/record.txt" 2>/dev/null)"
fi
if [[ $(rc replay) == 0 ]] && grep -q '"frames_out": *20' "$work/replay.json"; then
    ok "replay of the recording developed all 20 frames"
else
    bad "replay: rc $(rc replay): $(cat "$work/replay.json" "$work/replay.err" 2>/dev/null | head -c 600)"
fi
if python3 tools/dng/check.py --bars 8 "$work"/rec/frame_*.dng >"$work/dng-check.txt" 2>&1; then
    ok "exiftool -validate and LibRaw (rawpy) accept the 20 recorded DNGs, bars in order"
else
    bad "DNG check of vivid's recording: $(tail -c 1500 "$work/dng-check.txt")"
fi
# The full disk: a clean stop with the reason, exit status 1, every finished frame replayed.
written=$(sed -n 's/.*: \([0-9]*\) frames written.*/\1/p' "$work/full-record.txt" | tail -n 1)
if [[ $(rc full-record) == 1 && ${written:-0} -ge 1 && ${written:-0} -lt 100 ]] &&
    grep -q 'No space left on device.*the recording stopped after [0-9]* complete frames; `pinhole replay' "$work/full-record.txt" &&
    ! grep -q 'panicked' "$work/full-record.txt" &&
    ! grep -q '\.tmp$' "$work/full-ls.txt" &&
    [[ $(rc full-replay) == 0 ]] && grep -q "\"frames_out\": *$written\b" "$work/full-replay.json"; then
    ok "a disk full mid-record: $written frames written, a clean stop, all $written replayed: $(grep 'No space' "$work/full-record.txt")"
else
    bad "disk full: record rc $(rc full-record), replay rc $(rc full-replay): $(cat "$work/full-record.txt" "$work/full-ls.txt" "$work/full-replay.json" "$work/full-replay.err" 2>/dev/null | head -c 1200)"
fi
for cam in raw yuyv nv12; do
    saved=$(ls "$work/sub-$cam"/*.png 2>/dev/null | wc -l)
    if [[ $(rc sub-$cam) == 0 && $saved -ge 5 ]]; then
        ok "run on the $cam camera published frames that subscribe read ($saved saved)"
    else
        bad "run/subscribe $cam: rc $(rc sub-$cam): $(cat "$work/sub-$cam.txt" "$work/run-$cam.txt" 2>/dev/null | head -c 800)"
    fi
done
if [[ $(rc reload) == 0 ]] && grep -q 'brightness: 50' "$work/reload-brightness.txt" &&
    grep -q 'reload: camera controls from the next frame' "$work/run-reload.txt" &&
    grep -q 'reload refused' "$work/run-reload.txt" &&
    grep -q 'graph ended: 120 frames in' "$work/run-reload.txt"; then
    ok "SIGHUP applied a changed control while streaming and refused a broken config, the run went on"
else
    bad "reload: rc $(rc reload): $(cat "$work/reload-brightness.txt" "$work/run-reload.txt" 2>/dev/null | head -c 800)"
fi
if [[ $(rc reload-bad) != 0 && $(rc sub-stream-old) == 0 && $(rc reload-good) == 0 && $(rc sub-stream-new) == 0 ]] &&
    grep -qi 'refused' "$work/reload-bad.txt"; then
    ok "reload on the same device: MJPG refused ($(head -c 200 "$work/reload-bad.txt" | tr '\n' ' ')), frames went on; RG12 applied on a new stream"
else
    bad "same-device reload: bad rc $(rc reload-bad), good rc $(rc reload-good), subscribe $(rc sub-stream-old)/$(rc sub-stream-new): $(cat "$work/reload-bad.txt" "$work/reload-good.txt" "$work/run-stream.txt" 2>/dev/null | head -c 1500)"
fi
echo "---- run reports"
cat "$work"/run-*.txt 2>/dev/null | grep -E 'graph ended|camera ' || true

finish vivid
