#!/bin/sh
# Inside the VM's root filesystem as /usr/local/sbin/pinhole-vm-run, started by
# pinhole-vm-run.service once multi-user.target is up (see prepare.sh). Mounts the run's control
# directory (9p tag pinhole.ctl), runs its test script, and hands back over the same directory:
#   out        the script's output (the host follows it as it grows)
#   rc         its exit status, written last
#   journal    the whole boot's journal
#   t_ready    /proc/uptime when the test started (boot to multi-user.target)
ctl=/run/pinhole-vm
mkdir -p "$ctl"
if ! mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144 pinhole.ctl "$ctl"; then
    echo "pinhole-vm: cannot mount the control share" >/dev/console
    systemctl poweroff -ff
fi
cut -d' ' -f1 /proc/uptime >"$ctl/t_ready"
rc=0
bash "$ctl/guest-test.sh" >"$ctl/out" 2>&1 </dev/null || rc=$?
journalctl -b --no-pager -o short-monotonic >"$ctl/journal" 2>&1
cut -d' ' -f1 /proc/uptime >"$ctl/t_end"
echo "$rc" >"$ctl/rc.tmp" && mv "$ctl/rc.tmp" "$ctl/rc"
sync
systemctl poweroff -ff
