#!/usr/bin/env bash
# Build, once, what the real-systemd VM test (vm-test.sh) boots, and cache it in
# ${PINHOLE_VM_CACHE:-$HOME/.cache/pinhole-vm} next to tools/vivid's kernel:
#   - the kernel: tools/vivid/prepare.sh fetches the Debian 6.1 kernel and takes out its vmlinux;
#     this script reuses them;
#   - an initramfs: busybox-static and an /init (initramfs-init.sh) that loads the modules a
#     virtio disk with ext4 needs (plus 9p for the control share and vivid for a camera), mounts
#     the disk and switch_roots into systemd;
#   - a Debian 12 root filesystem made by debootstrap (minbase + systemd + procps), cached as a
#     tarball keyed by its package list so that CI's second run skips debootstrap (about 80 s);
#   - an ext4 image of it (mkfs.ext4 -d, no loop mount needed), with the guest's test unit and a
#     few units masked that only slow the boot down. The VM boots it with snapshot=on, so every
#     run starts from the same image and nothing has to be copied.
# Prints the file names to use as shell assignments (SYSTEMD_VM_*) on stdout.
#
# usage: prepare.sh [-q]     (-q: say nothing when all is cached)
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
vivid=$(cd "$here/../vivid" && pwd)
# shellcheck source-path=SCRIPTDIR source=../vivid/lib.sh
. "$vivid/lib.sh"

quiet=0
case "${1:-}" in
    -q) quiet=1 ;;
    "") ;;
    *) vm_die "usage: prepare.sh [-q]" ;;
esac
say() { [[ $quiet == 1 ]] || vm_log "$@"; }

# What the root filesystem holds besides debootstrap's minbase: systemd as PID 1, and procps
# for /bin/kill (pinhole.service's ExecReload) as every standard Debian install has it.
suite=bookworm
mirror=${PINHOLE_DEBIAN_MIRROR:-http://deb.debian.org/debian}
packages=(systemd systemd-sysv procps)
# Modules the initramfs loads (their dependencies come from modules.dep; crc32c is only a
# soft dependency of ext4, so it is named here).
modules=(virtio_pci virtio_blk crc32c_generic ext4 9pnet_virtio 9p vivid)

vm_need debootstrap debootstrap
vm_need mkfs.ext4 e2fsprogs
vm_need tar tar
vm_need sha256sum coreutils
"$vivid/prepare.sh" -q
# shellcheck source=/dev/null
. "$PINHOLE_VM_CACHE/current.env"
[[ $(id -u) == 0 ]] || vm_die "prepare.sh builds a root filesystem with debootstrap: run it as root"

exec 8>"$PINHOLE_VM_CACHE/.systemd-lock"
flock 8

# --- modules and the initramfs ------------------------------------------------------------
kdeb="$PINHOLE_VM_CACHE/debs/$VM_KERNEL_DEB.deb"
[[ -s $kdeb ]] || vm_die "$kdeb is missing: run tools/vivid/prepare.sh"
busybox_bin=$(command -v busybox) || vm_die "'busybox' not found: install busybox-static"
ikey=$(
    {
        printf '%s\n' "$VM_KERNEL_DEB" "${modules[@]}"
        cat "$here/initramfs-init.sh" "$here/prepare.sh"
        sha256sum "$busybox_bin"
    } | sha256sum | cut -c1-16
)
initrd="$PINHOLE_VM_CACHE/systemd-initrd-$ikey.cpio"
if [[ ! -s $initrd ]]; then
    say "building the initramfs (modules: ${modules[*]})"
    stage=$(mktemp -d "$PINHOLE_VM_CACHE/systemd-stage.XXXXXX")
    trap 'rm -rf "$stage"' EXIT
    tree=$stage/deb
    mkdir -p "$tree"
    dpkg-deb --fsys-tarfile "$kdeb" | tar -x -C "$tree" --wildcards './lib/modules/*'
    mdir="$tree/lib/modules/$VM_KVER"
    [[ -d $mdir ]] || vm_die "$kdeb has no lib/modules/$VM_KVER"
    depmod -b "$tree" "$VM_KVER"
    root=$stage/root
    mkdir -p "$root"/{bin,sbin,usr/bin,usr/sbin,proc,sys,dev,newroot,lib/modules/"$VM_KVER"}
    declare -A need=()
    for m in "${modules[@]}"; do
        line=$(grep -E "(^|/)${m}\.ko(\.xz|\.zst|\.gz)?:" "$mdir/modules.dep" || true)
        if [[ -z $line ]]; then
            grep -qE "(^|/)${m}\.ko$" "$mdir/modules.builtin" && continue
            vm_die "module $m is neither in $VM_KVER's modules.dep nor built in"
        fi
        for f in ${line/:/}; do need[$f]=1; done
    done
    for f in "${!need[@]}"; do
        dest="$root/lib/modules/$VM_KVER/${f%.xz}"
        mkdir -p "$(dirname "$dest")"
        case $f in
            *.ko.xz) xz -dc "$mdir/$f" >"$dest" ;;
            *) cp "$mdir/$f" "$dest" ;;
        esac
    done
    cp "$mdir"/modules.builtin* "$mdir/modules.order" "$root/lib/modules/$VM_KVER/"
    depmod -b "$root" "$VM_KVER"
    cp "$busybox_bin" "$root/bin/busybox"
    for a in sh mount umount mkdir cat modprobe switch_root sleep echo poweroff grep tr; do
        ln -s busybox "$root/bin/$a"
    done
    install -m 0755 "$here/initramfs-init.sh" "$root/init"
    vm_cpio "$root" "$initrd.tmp"
    mv "$initrd.tmp" "$initrd"
    rm -rf "$stage"
    trap - EXIT
    find "$PINHOLE_VM_CACHE" -maxdepth 1 -name 'systemd-initrd-*.cpio' ! -name "${initrd##*/}" -delete
    say "initramfs: ${#need[@]} modules, $(du -h "$initrd" | cut -f1)"
fi

# --- the root filesystem (debootstrap, cached as a tarball) -------------------------------
rkey=$(printf '%s\n' "$suite" "$mirror" "${packages[@]}" | sha256sum | cut -c1-16)
tarball="$PINHOLE_VM_CACHE/systemd-rootfs-$suite-$rkey.tar"
if [[ ! -s $tarball ]]; then
    say "debootstrap $suite (minbase + ${packages[*]}) from $mirror; takes a minute or two"
    t0=$SECONDS
    ds=$(mktemp -d "$PINHOLE_VM_CACHE/systemd-ds.XXXXXX")
    trap 'rm -rf "$ds"' EXIT
    inc=$(
        IFS=,
        printf '%s' "${packages[*]}"
    )
    if ! debootstrap --variant=minbase --include="$inc" "$suite" "$ds/root" "$mirror" >"$ds/log" 2>&1; then
        tail -n 20 "$ds/log" >&2
        vm_die "debootstrap failed (log above); is $mirror reachable?"
    fi
    rm -rf "$ds/root/var/cache/apt/archives/"*.deb "$ds/root/var/lib/apt/lists/"*
    tar -C "$ds/root" --numeric-owner -cf "$tarball.tmp" .
    mv "$tarball.tmp" "$tarball"
    rm -rf "$ds"
    trap - EXIT
    find "$PINHOLE_VM_CACHE" -maxdepth 1 -name 'systemd-rootfs-*.tar' ! -name "${tarball##*/}" -delete
    say "root filesystem: $(du -h "$tarball" | cut -f1) in $((SECONDS - t0)) s"
fi

# --- the ext4 image: the tarball plus the guest's test unit -------------------------------
gkey=$(
    {
        printf '%s\n' "$rkey"
        cat "$here/prepare.sh" "$here/guest-run.sh"
    } | sha256sum | cut -c1-16
)
image="$PINHOLE_VM_CACHE/systemd-root-$gkey.ext4"
if [[ ! -s $image ]]; then
    say "building the ext4 image"
    st=$(mktemp -d "$PINHOLE_VM_CACHE/systemd-img.XXXXXX")
    trap 'rm -rf "$st"' EXIT
    r=$st/root
    mkdir -p "$r"
    tar -C "$r" --numeric-owner -xf "$tarball"
    echo pinhole-vm >"$r/etc/hostname"
    printf '# the root is mounted by the initramfs (rw)\n' >"$r/etc/fstab"
    : >"$r/etc/machine-id" # a new one each boot (the image is a snapshot)
    # The test: a oneshot unit after multi-user.target that mounts the control share, runs
    # the run's guest script and powers the VM off.
    install -m 0755 "$here/guest-run.sh" "$r/usr/local/sbin/pinhole-vm-run"
    cat >"$r/etc/systemd/system/pinhole-vm-run.service" <<'UNIT'
[Unit]
Description=pinhole VM test (tools/systemd/vm-test.sh)
After=multi-user.target
[Service]
Type=oneshot
ExecStart=/usr/local/sbin/pinhole-vm-run
StandardOutput=journal+console
[Install]
WantedBy=multi-user.target
UNIT
    mkdir -p "$r/etc/systemd/system/multi-user.target.wants"
    ln -sf /etc/systemd/system/pinhole-vm-run.service "$r/etc/systemd/system/multi-user.target.wants/"
    # No udev here (its coldplug costs seconds under TCG and nothing needs it): units that
    # would wait for a device unit, and timers, are masked.
    for u in getty.target serial-getty@ttyS0.service getty@tty1.service systemd-networkd.service \
        apt-daily.timer apt-daily-upgrade.timer e2scrub_all.timer e2scrub_reap.service fstrim.timer \
        systemd-timesyncd.service systemd-logind.service systemd-update-utmp.service \
        systemd-update-utmp-runlevel.service systemd-journal-flush.service \
        dpkg-db-backup.timer; do
        ln -sf /dev/null "$r/etc/systemd/system/$u"
    done
    # No generators either: none has anything to generate here (no fstab entries, no crypt or
    # verity devices, no SysV scripts of interest), and under TCG each costs a few tenths of a
    # second before systemd even queues the boot transaction.
    mkdir -p "$r/etc/systemd/system-generators"
    for g in "$r"/usr/lib/systemd/system-generators/*; do
        ln -sf /dev/null "$r/etc/systemd/system-generators/${g##*/}"
    done
    ln -sf /usr/lib/systemd/system/multi-user.target "$r/etc/systemd/system/default.target"
    # The journal in memory only (faster, and the image stays a snapshot).
    mkdir -p "$r/etc/systemd/journald.conf.d"
    printf '[Journal]\nStorage=volatile\n' >"$r/etc/systemd/journald.conf.d/vm.conf"
    rm -f "$image.tmp"
    truncate -s 1G "$image.tmp"
    mkfs.ext4 -q -F -L pinhole-root -d "$r" "$image.tmp"
    mv "$image.tmp" "$image"
    rm -rf "$st"
    trap - EXIT
    find "$PINHOLE_VM_CACHE" -maxdepth 1 -name 'systemd-root-*.ext4' ! -name "${image##*/}" -delete
fi

printf 'SYSTEMD_VM_KERNEL=%q\nSYSTEMD_VM_INITRD=%q\nSYSTEMD_VM_IMAGE=%q\n' \
    "$VM_KERNEL" "$initrd" "$image"
