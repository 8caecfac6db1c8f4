#!/usr/bin/env bash
# pinhole against a media-controller pipeline: the kernel's vimc driver in the VM (run by
# .ci/run, runnable by hand from the repo root). Two VM runs:
#   1. tests/vimc.rs (--features full): every Bayer order and depth from vimc's default
#      (RGB888) state with the colour bars checked, the default choice, sensor controls set and
#      read back with a flip, a mismatch set by hand repaired and impossible formats refused;
#   2. the command line as a user runs it: `cameras --devices` shows the pipeline, `record`
#      from "Raw Capture 0" in each Bayer format starting from the default state each time,
#      `replay` of each recording, and `run` with a vimc camera that `subscribe` reads.
# The recorded DNGs are then checked on the host with exiftool and LibRaw (tools/dng/check.py).
# Exit status 0 when every check passed.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
cd "$repo"

# shellcheck source=checks.sh
. "$here/checks.sh"

echo "== building with --features full"
cargo build --features full --bin pinhole
test_bin=$(test_binary vimc)

"$here/prepare.sh" -q --vimc

echo "== run 1: tests/vimc.rs in the VM"
status=0
"$here/run.sh" --vimc --timeout 600 --bin "$test_bin" -- \
    "PINHOLE_VIMC=1 $(basename "$test_bin") --test-threads=1 --nocapture" || status=$?
if [[ $status == 0 ]]; then ok "tests/vimc.rs passed in the VM"; else bad "tests/vimc.rs: exit status $status"; fi

echo "== run 2: the command line in the VM"
work=$repo/target/vimc-cli
rm -rf "$work"
mkdir -p "$work"
formats="BA81 GBRG GRBG RGGB BG10 GB10 BA10 RG10 BG12 GB12 BA12 RG12"
cat >"$work/camera.toml" <<TOML
# vimc's Raw Capture 0, behind its media controller: pinhole sets Sensor A's pad itself.
[source.v4l2]
device = "/dev/video0"
format = "RG10"
# Small: the VM's one emulated CPU develops a few frames a second (vimc sends about 49).
size = "320x240"
controls = { show_information = "None", horizontal_flip = true }
[isp]
white_balance = "none"
[isp.undistort]
enabled = false
[publish]
enabled = true
camera = "vimc"
TOML
cat >"$work/guest.sh" <<GUEST
set -u
w=$work
cd \$w
reset() {
    media-ctl -d /dev/media0 -V '"Sensor A":0[fmt:RGB888_1X24/640x480]' &&
        v4l2-ctl -d /dev/video0 -v width=640,height=480,pixelformat=RGB3
}
pinhole cameras --devices >devices.txt 2>&1; echo \$? >devices.rc
for f in $formats; do
    reset >reset-\$f.txt 2>&1
    pinhole record --device /dev/video0 --format \$f --size 640x480 --frames 5 -o rec-\$f >record-\$f.txt 2>&1; echo \$? >record-\$f.rc
    media-ctl -d /dev/media0 --get-v4l2 '"Sensor A":0' >pad-\$f.txt 2>&1
    pinhole replay rec-\$f --json >replay-\$f.json 2>replay-\$f.err; echo \$? >replay-\$f.rc
done
reset >/dev/null 2>&1
pinhole run --config camera.toml --frames 1500 >run.txt 2>&1 &
pid=\$!
sleep 4
pinhole subscribe vimc --count 5 --save sub >sub.txt 2>&1; echo \$? >sub.rc
v4l2-ctl -d /dev/v4l-subdev0 -C horizontal_flip >flip.txt 2>&1
kill \$pid 2>/dev/null
wait
GUEST
status=0
"$here/run.sh" --vimc --timeout 600 --bin target/debug/pinhole -- sh "$work/guest.sh" || status=$?
[[ $status == 0 ]] || bad "the command-line run: exit status $status"

rc() { cat "$work/$1.rc" 2>/dev/null || echo missing; }
if [[ $(rc devices) == 0 ]] && grep -q 'media pipeline: /dev/media0' "$work/devices.txt" &&
    grep -q 'chain:   Sensor A -> Raw Capture 0' "$work/devices.txt" &&
    grep -q 'SRGGB12_1X12' "$work/devices.txt" && grep -q 'horizontal_flip.*v4l-subdev0' "$work/devices.txt" &&
    ! grep -q 'Inappropriate ioctl' "$work/devices.txt"; then
    ok "cameras --devices shows the media pipeline, the sensor's formats and its sub-device controls"
else
    bad "cameras --devices: $(head -c 1500 "$work/devices.txt" 2>/dev/null)"
fi
dngs=()
for f in $formats; do
    n=$(find "$work/rec-$f" -name 'frame_*.dng' 2>/dev/null | wc -l)
    if [[ $(rc record-$f) == 0 && $n == 5 && $(rc replay-$f) == 0 ]] &&
        grep -q '"frames_out": *5' "$work/replay-$f.json"; then
        ok "record $f from the RGB888 default: 5 frames, replayed ($(grep -o 'fmt:[A-Z0-9_]*/[0-9x]*' "$work/pad-$f.txt"))"
        dngs+=("$work/rec-$f"/frame_*.dng)
    else
        bad "record $f: rc $(rc record-$f), $n frames, replay rc $(rc replay-$f): $(cat "$work/record-$f.txt" "$work/replay-$f.err" 2>/dev/null | head -c 800)"
    fi
done
saved=$(find "$work/sub" -name '*.png' 2>/dev/null | wc -l)
if [[ $(rc sub) == 0 && $saved -ge 5 ]] && grep -q 'horizontal_flip: 1' "$work/flip.txt"; then
    ok "run with a vimc camera published frames that subscribe read ($saved saved); the flip was set on the sensor"
else
    bad "run/subscribe: rc $(rc sub): $(cat "$work/sub.txt" "$work/run.txt" "$work/flip.txt" 2>/dev/null | head -c 1200)"
fi
if [[ -f tools/dng/check.py && ${#dngs[@]} -gt 0 ]]; then
    if python3 tools/dng/check.py --bars 8 "${dngs[@]}" >"$work/dng-check.txt" 2>&1; then
        ok "exiftool -validate and LibRaw (rawpy) accept all ${#dngs[@]} recorded DNGs, bars in order"
    else
        bad "DNG check: $(tail -c 1500 "$work/dng-check.txt")"
    fi
fi

finish vimc
