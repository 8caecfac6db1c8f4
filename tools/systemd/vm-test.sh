#!/usr/bin/env bash
# pinhole.service under a real systemd: boots Debian 12 (systemd 252 as PID 1) in qemu (TCG),
# installs the .deb with dpkg inside, and runs tools/systemd/guest-test.sh there: the unit reaches
# READY (after modprobe@videodev/mc), a user in group pinhole reads frames, `systemctl reload` is
# applied and returns 0, a refused one (a config that does not load, a camera pointed at a
# missing recording) returns non-zero with the old config still running, one stalled camera is
# restarted without a watchdog kill, hung band workers get the daemon killed by the watchdog and
# restarted, the sandbox kills nothing and a stop is clean, systemd-analyze verify/security pass
# against the installed unit. Run as root (debootstrap,
# file ownership in the image) from anywhere in the repository.
#
# usage: vm-test.sh [--deb FILE] [--timeout S] [--smp N] [--mem M] [--console] [--keep]
#                   [--pre-notify]
#   --deb FILE    test this package instead of building one (tools/systemd/build-deb.sh)
#   --console     stream the guest's console (kernel, systemd) to stderr
#   --keep        keep the run's directory (journal, dpkg log, subscriber output)
#   --pre-notify  for a daemon without sd_notify: a drop-in with Type=simple, a single-camera
#                 config, PrivateTmp=no and user pinhole as the subscriber (the harness's own
#                 debugging; iceoryx2 0.10 lets only the same user in without share::ipc)
# Exit status: the guest's (0 when every check passed), 124 on timeout, 125 when the harness
# itself failed.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
# shellcheck source-path=SCRIPTDIR source=../vivid/lib.sh
. "$repo/tools/vivid/lib.sh"

deb="" timeout_s=900 smp=2 mem=1024M console=0 keep=0 pre_notify=0
while [[ $# -gt 0 ]]; do
    case $1 in
        --deb) deb=${2?--deb needs a file} && shift 2 ;;
        --timeout) timeout_s=${2?} && shift 2 ;;
        --smp) smp=${2?} && shift 2 ;;
        --mem) mem=${2?} && shift 2 ;;
        --console) console=1 && shift ;;
        --keep) keep=1 && shift ;;
        --pre-notify) pre_notify=1 && shift ;;
        -h | --help) sed -n '2,/^set -e/p' "$0" | sed '$d; s/^# \{0,1\}//' && exit 0 ;;
        *) vm_die "unknown option $1 (see --help)" ;;
    esac
done
[[ $timeout_s =~ ^[0-9]+$ ]] || vm_die "--timeout takes whole seconds, not '$timeout_s'"
vm_need qemu-system-x86_64 qemu-system-x86
vm_need timeout coreutils

t_begin=$(date +%s.%N)
if [[ -z $deb ]]; then
    deb=$("$repo/tools/systemd/build-deb.sh" --print-path)
fi
[[ -s $deb ]] || vm_die "no package at '$deb'"
t_deb=$(date +%s.%N)
eval "$("$here/prepare.sh" -q)"
t_prep=$(date +%s.%N)

run=$(mktemp -d "${TMPDIR:-/tmp}/pinhole-systemd-vm.XXXXXX")
qpid="" tpid=""
# shellcheck disable=SC2317 # called from the EXIT trap
cleanup() {
    [[ -z $qpid ]] || kill "$qpid" 2>/dev/null || true
    [[ -z $tpid ]] || kill "$tpid" 2>/dev/null || true
    if [[ $keep == 1 ]]; then vm_log "kept $run"; else rm -rf "$run"; fi
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

ctl=$run/ctl
mkdir -p "$ctl"
[[ $(dpkg-deb -f "$deb" Package) == pinhole ]] || vm_die "$deb is not a pinhole package"
cp "$deb" "$ctl/pinhole_$(dpkg-deb -f "$deb" Version)_$(dpkg-deb -f "$deb" Architecture).deb"
# A small recording for the checks after the first (see guest-test.sh), made once with the
# package's own binary and kept in target/.
small=$repo/target/systemd-vm/small-320x240
if [[ ! -s $small/recording.toml ]]; then
    mkdir -p "$repo/target/systemd-vm"
    dpkg-deb --fsys-tarfile "$deb" | tar -xO ./usr/bin/pinhole >"$run/pinhole"
    chmod +x "$run/pinhole"
    rm -rf "$small" "$small.tmp"
    "$run/pinhole" synth --out "$small.tmp" --size 320x240 --pattern rggb --bits 12 --frames 3 --seed 1 >&2
    mv "$small.tmp" "$small"
fi
mkdir -p "$ctl/small"
cp "$small"/recording.toml "$small"/camera_info.yaml "$small"/frame_*.dng "$ctl/small/"
cat >"$ctl/light.toml" <<'EOF'
# vm-test.sh's light config: 320x240, no undistortion, 30 fps.
[isp]
demosaic = "bilinear"
[isp.undistort]
enabled = false
[publish]
enabled = true
[[camera]]
name = "replay0"
[camera.source]
path = "/srv/pinhole-test/small"
loop = true
pacing = "fixed"
rate = 30.0
EOF
# What the reload check adds to the config: a second camera.
cat >"$ctl/reload-add.toml" <<'EOF'
[[camera]]
name = "replay1"
[camera.source]
path = "/srv/pinhole-test/small"
loop = true
pacing = "fixed"
rate = 15.0
EOF
# Two cameras: the replay and vivid's capture node.
cat "$ctl/light.toml" - >"$ctl/camera.toml" <<'EOF'
[[camera]]
name = "front"
[camera.source.v4l2]
device = "/dev/video0"
format = "RG10"
size = "320x180"
fps = 15
EOF
install -m 0644 "$here/guest-test.sh" "$ctl/guest-test.sh"
echo notify >"$ctl/expect-type"
if [[ $pre_notify == 1 ]]; then
    echo simple >"$ctl/expect-type"
    # The single-camera shape has no second camera to add: the reload check fails here.
    : >"$ctl/reload-add.toml"
    # Without the access work iceoryx2 lets only the daemon's own user in.
    echo pinhole >"$ctl/subscriber"
    echo /etc/pinhole/single.toml >"$ctl/config-path"
    cat >"$ctl/light.toml" <<'EOF'
[source]
path = "/srv/pinhole-test/small"
loop = true
pacing = "fixed"
rate = 30.0
[isp]
demosaic = "bilinear"
[isp.undistort]
enabled = false
[publish]
enabled = true
camera = "replay0"
EOF
    cat >"$ctl/camera.toml" <<'EOF'
[source.v4l2]
device = "/dev/video0"
format = "RG10"
size = "320x180"
fps = 15
[isp]
demosaic = "bilinear"
[isp.undistort]
enabled = false
[publish]
enabled = true
camera = "front"
EOF
    cat >"$ctl/pre-install.sh" <<'EOF'
mkdir -p /etc/systemd/system/pinhole.service.d /etc/pinhole
cat >/etc/pinhole/single.toml <<'TOML'
[source]
path = "/usr/share/pinhole/recordings/synth-720p-rggb12"
loop = true
[isp]
demosaic = "malvar"
[publish]
enabled = true
camera = "replay0"
TOML
cat >/etc/systemd/system/pinhole.service.d/pre-notify.conf <<'UNIT'
[Service]
Type=simple
WatchdogSec=0
PrivateTmp=no
ReadWritePaths=/tmp
ExecStart=
ExecStart=/usr/bin/pinhole run --config /etc/pinhole/single.toml
UNIT
EOF
fi

q() { printf '%s' "${1//,/,,}"; }
# shellcheck disable=SC2054 # the commas are qemu's
args=(
    -accel tcg -M pc -cpu Nehalem -m "$mem" -smp "$smp"
    -nographic -nodefaults -no-reboot -monitor none
    -kernel "$SYSTEMD_VM_KERNEL" -initrd "$SYSTEMD_VM_INITRD"
    -append "console=ttyS0 quiet loglevel=3 panic=-1 mitigations=off tsc=reliable no_timer_check cryptomgr.notests systemd.show_status=false fsck.mode=skip pinhole.vivid=n_devs=1,node_types=0x1"
    -drive "file=$(q "$SYSTEMD_VM_IMAGE"),if=virtio,format=raw,snapshot=on"
    -serial "file:$(q "$run/console.log")"
    -virtfs "local,path=$(q "$ctl"),mount_tag=pinhole.ctl,security_model=none,id=ctl"
)
: >"$ctl/out"
: >"$run/console.log"
t_boot=$(date +%s.%N)
timeout -k 5 "$timeout_s" qemu-system-x86_64 "${args[@]}" </dev/null >"$run/qemu.log" 2>&1 &
qpid=$!
tail -c +1 -F --pid="$qpid" "$ctl/out" 2>/dev/null &
tpid=$!
if [[ $console == 1 ]]; then
    tail -c +1 -f --pid="$qpid" "$run/console.log" | sed -u 's/^/[console] /' >&2 &
fi
qrc=0
wait "$qpid" || qrc=$?
qpid=""
wait "$tpid" 2>/dev/null || true
tpid=""
t_end=$(date +%s.%N)

awk -v a="$t_begin" -v d="$t_deb" -v p="$t_prep" -v b="$t_boot" -v e="$t_end" \
    -v r="$(cat "$ctl/t_ready" 2>/dev/null || echo '?')" -v g="$(cat "$ctl/t_end" 2>/dev/null || echo '?')" 'BEGIN {
    printf "pinhole-vm: timings: package %.1f s, prepare %.1f s, VM %.1f s (boot to multi-user.target %s s guest uptime, tests %s s), total %.1f s\n",
        d - a, p - d, e - b, r, (r == "?" || g == "?") ? "?" : sprintf("%.1f", g - r), e - a
}' >&2

show_failure() {
    vm_log "last lines of the guest console:"
    sed -e 's/\x1b\[[0-9;?]*[A-Za-z]//g' "$run/console.log" | grep -v '^$' | tail -n 25 | sed 's/^/    /' >&2 || true
    if [[ -s $ctl/journal ]]; then
        vm_log "last lines of the guest journal (all of it: --keep, $run/ctl/journal):"
        grep -E 'pinhole|systemd\[1\]' "$ctl/journal" | tail -n 40 | sed 's/^/    /' >&2
    fi
    [[ ! -s $run/qemu.log ]] || sed 's/^/    qemu: /' "$run/qemu.log" >&2
}
if [[ $qrc == 124 || $qrc == 137 ]]; then
    printf 'pinhole-vm: error: timed out after %s s: qemu killed\n' "$timeout_s" >&2
    show_failure
    exit 124
fi
if [[ ! -s $ctl/rc ]]; then
    printf 'pinhole-vm: error: the guest stopped without an exit status (qemu exit %s)\n' "$qrc" >&2
    show_failure
    exit 125
fi
rc=$(cat "$ctl/rc")
[[ $rc =~ ^[0-9]+$ ]] || vm_die "the guest wrote a bad exit status '$rc'"
[[ $rc == 0 ]] || show_failure
exit "$rc"
