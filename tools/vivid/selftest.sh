#!/usr/bin/env bash
# Prove the vivid VM harness end to end: two VM runs.
#   1. vivid's nodes are there (single- and multi-planar), their formats list, 10 SRGGB10 640x360
#      frames stream from each onto the share and are exactly 10 frames long on the host, and
#      vivid.0 unbinds and binds again with its nodes back (and what happens to the node numbers
#      when a node is held open across it, for information);
#   2. a failing guest command's exit status (42) and output come back.
# Prints the timings of the runs. Exit status 0 when all is well.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
run=$here/run.sh
t_all=$(date +%s.%N)

failures=0
ok() { printf 'ok   - %s\n' "$*"; }
bad() {
    printf 'FAIL - %s\n' "$*"
    failures=$((failures + 1))
}
since() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }'; }

work=$(mktemp -d "${TMPDIR:-/tmp}/pinhole-vivid-selftest.XXXXXX")
trap 'rm -rf "$work"' EXIT

"$here/prepare.sh"

# --- run 1: devices, formats, streaming, unbind/bind ---------------------------------------
cat >"$work/guest.sh" <<'GUEST'
# Runs in the guest (busybox sh) with $1 = the shared work directory.
w=$1
fail() { echo "guest: $*" >&2; exit 1; }
nodes() { ls /dev/video* 2>/dev/null | tr '\n' ' '; }

echo "== v4l2-ctl --list-devices"
v4l2-ctl --list-devices

# The capture nodes, by their capabilities.
sp="" mp=""
for d in /dev/video*; do
    info=$(v4l2-ctl -d "$d" --info 2>/dev/null)
    case $info in
        *"Video Capture Multiplanar"*) [ -n "$mp" ] || mp=$d ;;
        *"Video Capture"*) [ -n "$sp" ] || sp=$d ;;
    esac
done
echo "single-planar capture node: ${sp:-none}"
echo "multi-planar capture node: ${mp:-none}"
[ -n "$sp" ] && [ -n "$mp" ] || fail "expected a single- and a multi-planar capture node"
echo "$sp $mp" >"$w/nodes"

for d in "$sp" "$mp"; do
    echo "== v4l2-ctl -d $d --list-formats"
    v4l2-ctl -d "$d" --list-formats
done

stream() { # NODE FILE COUNT
    rm -f "$2"
    v4l2-ctl -d "$1" --set-fmt-video=width=640,height=360,pixelformat=RG10 || return 1
    v4l2-ctl -d "$1" --get-fmt-video | sed -n 's/.*Size Image *: *\([0-9]*\).*/\1/p' | head -n 1 >"$2.sizeimage"
    v4l2-ctl -d "$1" --stream-mmap --stream-count="$3" --stream-to="$2"
}
echo "== streaming 10 frames of RG10 640x360 from $sp and $mp"
t0=$(cut -d' ' -f1 /proc/uptime)
stream "$sp" "$w/sp.raw" 10
stream "$mp" "$w/mp.raw" 10
t1=$(cut -d' ' -f1 /proc/uptime)
echo "stream_seconds $t0 $t1" >"$w/stream_time"

echo "== unbind/bind vivid.0"
echo "nodes before: $(nodes)"
echo "$(nodes)" >"$w/nodes_before"
echo vivid.0 >/sys/bus/platform/drivers/vivid/unbind || fail "unbind failed"
echo "nodes after unbind: $(nodes)"
echo "$(nodes)" >"$w/nodes_unbound"
echo vivid.0 >/sys/bus/platform/drivers/vivid/bind || fail "bind failed"
echo "nodes after bind: $(nodes)"
echo "$(nodes)" >"$w/nodes_rebound"
stream "$sp" "$w/rebound.raw" 2

echo "== unbind/bind with $sp held open"
exec 3<"$sp"
echo vivid.0 >/sys/bus/platform/drivers/vivid/unbind
echo "nodes after unbind, $sp open: $(nodes)"
echo vivid.0 >/sys/bus/platform/drivers/vivid/bind
echo "nodes after bind, $sp open: $(nodes)"
echo "$(nodes)" >"$w/nodes_held"
exec 3<&-
echo "nodes once it is closed: $(nodes)"
GUEST

t_run=$(date +%s.%N)
status=0
"$run" --timings --share "$work" -- sh "$work/guest.sh" "$work" </dev/null \
    >"$work/out1" 2>"$work/err1" || status=$?
run1_s=$(since "$t_run")
echo "---- run 1, stdout"
cat "$work/out1"
echo "---- run 1, stderr"
cat "$work/err1"
echo "----"
if [[ $status == 0 ]]; then ok "run 1: the guest script succeeded"; else bad "run 1: exit status $status"; fi

if grep -q 'platform:vivid-000' "$work/out1" && grep -q 'platform:vivid-001' "$work/out1"; then
    ok "v4l2-ctl --list-devices shows vivid-000 and vivid-001"
else
    bad "v4l2-ctl --list-devices does not show both vivid instances"
fi
sp="" mp=""
read -r sp mp <"$work/nodes" 2>/dev/null || true
if [[ -n $mp ]]; then ok "capture nodes: single-planar $sp, multi-planar $mp"; else bad "capture nodes not found"; fi
if grep -q "'RG10'" "$work/out1"; then ok "RG10 (SRGGB10) is among the formats listed"; else
    bad "RG10 is not in the format lists"
fi

frame=$((640 * 360 * 2))
for f in sp mp; do
    size=$(stat -c %s "$work/$f.raw" 2>/dev/null || echo 0)
    sizeimage=$(cat "$work/$f.raw.sizeimage" 2>/dev/null || echo "?")
    if [[ $size == $((10 * frame)) && $sizeimage == "$frame" ]]; then
        ok "$f: 10 frames of RG10 640x360 on the host, $size bytes (sizeimage $sizeimage)"
    else
        bad "$f: $size bytes on the host, expected $((10 * frame)) (sizeimage $sizeimage)"
    fi
done

before=$(cat "$work/nodes_before" 2>/dev/null || echo "?")
unbound=$(cat "$work/nodes_unbound" 2>/dev/null || echo "?")
rebound=$(cat "$work/nodes_rebound" 2>/dev/null || echo "?")
size=$(stat -c %s "$work/rebound.raw" 2>/dev/null || echo 0)
if [[ -z ${unbound// /} && $rebound == "$before" && $size == $((2 * frame)) ]]; then
    ok "unbind removes every node ($before), bind brings the same ones back, and they stream"
else
    bad "unbind/bind: before '$before', unbound '$unbound', rebound '$rebound', $size bytes streamed"
fi
printf 'info - with %s held open across unbind/bind the nodes are: %s\n' \
    "${sp:-?}" "$(cat "$work/nodes_held" 2>/dev/null || echo "?")"

# --- run 2: a failing command --------------------------------------------------------------
t_run2=$(date +%s.%N)
status=0
out=$("$run" --no-vivid --no-share -- 'echo about to fail; echo to stderr >&2; exit 42' </dev/null 2>"$work/err2") ||
    status=$?
run2_s=$(since "$t_run2")
if [[ $status == 42 && $out == "about to fail" && $(cat "$work/err2") == "to stderr" ]]; then
    ok "a failing guest command's exit status (42), stdout and stderr come back apart"
else
    bad "failing command: status $status, stdout '$out', stderr '$(cat "$work/err2")'"
fi

echo
grep 'pinhole-vm: timings:' "$work/err1" | sed 's/^pinhole-vm: timings:/timings, run 1:/' || true
read -r _ s0 s1 <"$work/stream_time" 2>/dev/null &&
    awk -v a="$s0" -v b="$s1" 'BEGIN { printf "timings, run 1: streaming 2 x 10 frames took %.2f s (guest)\n", b - a }'
echo "timings: run 1 ${run1_s} s, run 2 (no vivid) ${run2_s} s, whole selftest $(since "$t_all") s"
if [[ $failures == 0 ]]; then
    echo "selftest: all passed"
else
    echo "selftest: $failures failed"
    exit 1
fi
