#!/bin/sh
# The initramfs's /init for the real-systemd VM (busybox sh; built into the initramfs by
# prepare.sh). Loads what the root disk needs (virtio, ext4), 9p for the control share, and vivid
# when the kernel command line says pinhole.vivid=PARAMS (commas for spaces), mounts /dev/vda and
# hands over to systemd as PID 1.
export PATH=/bin:/sbin:/usr/bin:/usr/sbin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev

die() {
    echo "pinhole-vm initramfs: $*" >/dev/console
    poweroff -f
    sleep 5
}

for m in virtio_pci virtio_blk crc32c_generic ext4 9pnet_virtio 9p; do
    modprobe "$m" || die "modprobe $m failed"
done
vivid=""
# shellcheck disable=SC2013 # the command line is words
for w in $(cat /proc/cmdline); do
    case $w in pinhole.vivid=*) vivid=${w#pinhole.vivid=} ;; esac
done
if [ -n "$vivid" ]; then
    # shellcheck disable=SC2046 # several parameters
    modprobe vivid $(echo "$vivid" | tr , ' ') || die "modprobe vivid failed"
fi

# virtio_blk probes asynchronously: wait for the disk (at most 10 s).
i=0
while [ ! -b /dev/vda ] && [ $i -lt 100 ]; do
    sleep 0.1
    i=$((i + 1))
done
# shellcheck disable=SC2012 # for a person to read
mount -t ext4 -o rw /dev/vda /newroot ||
    die "cannot mount /dev/vda ($(ls /dev | tr '\n' ' '); partitions: $(cat /proc/partitions))"
umount /proc /sys /dev
exec switch_root /newroot /sbin/init
