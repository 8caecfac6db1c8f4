#!/bin/sh
# The guest's /init (busybox sh), put into the base initramfs by prepare.sh.
#
# run.sh hands it a control directory over 9p (tag pinhole.ctl), mounted at /run/pinhole-vm:
#   cmd    the command, run with sh -c
#   cwd    the directory to run it in (falls back to /)
#   share  the host directory shared under tag pinhole.share, mounted at that same path (may be empty)
#   vivid  vivid's module parameters (no file: vivid is not loaded)
#   vimc   vimc's module parameters (no file: vimc is not loaded; run.sh adds the module only then)
# and two virtio-serial ports, pinhole.stdout and pinhole.stderr, that are the command's
# standard output and error. /init writes back into the control directory:
#   rc           the command's exit status, written after its output has been consumed by the host
#   setup_error  why the command could not be started, instead of rc
#   t_start, t_end  /proc/uptime when the command started and ended
# The kernel's console (ttyS0) only ever carries the kernel's and this script's own messages.

export PATH=/usr/local/bin:/usr/local/sbin:/usr/bin:/usr/sbin:/bin:/sbin
export HOME=/root TERM=dumb
ctl=/run/pinhole-vm

halt() {
    sync
    poweroff -f
    sleep 5 # poweroff -f does not return; if it did, init exiting panics, and -no-reboot ends qemu
}

fail() {
    echo "pinhole-vm init: $*" >&2
    if [ -d "$ctl" ] && mountpoint -q "$ctl"; then
        echo "$*" >"$ctl/setup_error"
    fi
    halt
}

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
mkdir -p /dev/shm /dev/pts
mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs /dev/shm
mount -t devpts devpts /dev/pts 2>/dev/null
mount -t tmpfs -o mode=1777,nosuid,nodev tmpfs /tmp
mount -t tmpfs -o mode=0755,nosuid,nodev tmpfs /run
ln -sf /proc/self/fd /dev/fd
ln -sf /proc/self/fd/0 /dev/stdin
ln -sf /proc/self/fd/1 /dev/stdout
ln -sf /proc/self/fd/2 /dev/stderr
hostname pinhole-vm

for m in virtio_pci virtio_console 9pnet_virtio 9p; do
    modprobe "$m" || fail "modprobe $m failed"
done

mkdir -p "$ctl"
mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144 pinhole.ctl "$ctl" ||
    fail "cannot mount the control share (tag pinhole.ctl)"

share=$(cat "$ctl/share" 2>/dev/null)
if [ -n "$share" ]; then
    mkdir -p "$share" || fail "cannot create mount point $share"
    mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144,cache=mmap pinhole.share "$share" ||
        fail "cannot mount the share at $share (tag pinhole.share)"
fi

# The output ports, found by name (no udev here, so no /dev/virtio-ports links).
out="" err=""
for p in /sys/class/virtio-ports/*; do
    [ -e "$p/name" ] || continue
    case $(cat "$p/name") in
        pinhole.stdout) out=/dev/${p##*/} ;;
        pinhole.stderr) err=/dev/${p##*/} ;;
    esac
done
{ [ -n "$out" ] && [ -n "$err" ]; } || fail "virtio-serial ports pinhole.stdout/pinhole.stderr not found"

if [ -e "$ctl/vivid" ]; then
    # Unquoted on purpose: the file holds several module parameters.
    # shellcheck disable=SC2046
    modprobe vivid $(cat "$ctl/vivid") 2>"$ctl/vivid.log" ||
        fail "modprobe vivid $(cat "$ctl/vivid") failed: $(cat "$ctl/vivid.log")"
fi

if [ -e "$ctl/vimc" ]; then
    # shellcheck disable=SC2046
    modprobe vimc $(cat "$ctl/vimc") 2>"$ctl/vimc.log" ||
        fail "modprobe vimc $(cat "$ctl/vimc") failed: $(cat "$ctl/vimc.log")"
fi

cwd=$(cat "$ctl/cwd" 2>/dev/null)
cd "${cwd:-/}" 2>/dev/null || cd /
cut -d' ' -f1 /proc/uptime >"$ctl/t_start"
# Writes to a virtio-serial port block until the host has taken the data, so once the command
# has exited all of its output is on the host and rc can follow.
sh -c "$(cat "$ctl/cmd")" >"$out" 2>"$err" </dev/null
rc=$?
cut -d' ' -f1 /proc/uptime >"$ctl/t_end"
echo "$rc" >"$ctl/rc.tmp" && mv "$ctl/rc.tmp" "$ctl/rc"
halt
