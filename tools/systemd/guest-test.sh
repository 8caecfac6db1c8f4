#!/bin/bash
# shellcheck disable=SC2015 # "A && ok || bad": ok never fails
# The checks vm-test.sh runs inside the VM, as root, under a real systemd (PID 1), from the run's
# control directory (/run/pinhole-vm, 9p). It installs the .deb there with dpkg and checks
# pinhole.service as a box would run it. One line per check ("ok   - ..." / "FAIL - ..."), the
# numbers the report needs ("time: ..."), and "N passed, N failed" at the end; exit status 0 when
# every check passed.
set -u
ctl=/run/pinhole-vm
export SYSTEMD_PAGER="" SYSTEMD_COLORS=0 LC_ALL=C.UTF-8
passed=0 failed=0
ok() {
    printf 'ok   - %s\n' "$*"
    passed=$((passed + 1))
}
bad() {
    printf 'FAIL - %s\n' "$*"
    failed=$((failed + 1))
}
info() { printf '       %s\n' "$*"; }
uptime_s() { cut -d' ' -f1 /proc/uptime; }
prop() { systemctl show -P "$1" pinhole.service; }
# wait_for SECONDS COMMAND...: poll COMMAND every 0.2 s until it succeeds; 1 when it never did.
wait_for() {
    local end=$(($(date +%s) + $1))
    shift
    while ! "$@"; do
        (($(date +%s) < end)) || return 1
        sleep 0.2
    done
}
is_active() { [[ $(prop ActiveState) == active ]]; }
expect_type=$(cat "$ctl/expect-type")
# up [CAMERA]: the service is up. With Type=notify that is ActiveState=active, which systemd
# only enters at READY=1 (every camera publishing or waiting for its device). A Type=simple
# daemon (vm-test.sh --pre-notify) is active at once, so then the daemon's own "publishing
# pinhole/CAMERA/frames" line in the journal has to say it.
up() {
    is_active || return 1
    [[ $expect_type == notify ]] && return 0
    journalctl -u pinhole.service --no-pager -o cat _PID="$(prop MainPID)" |
        grep -qF "publishing pinhole/${1:-$camera}/frames"
}
journal_since() { journalctl -u pinhole.service --no-pager -o short-monotonic --after-cursor="$1"; }
cursor() { journalctl --no-pager -n 0 --show-cursor | sed -n 's/^-- cursor: //p'; }
# The unit's settings that this run changes, in one drop-in each, removed by undrop.
dropin() {
    mkdir -p /etc/systemd/system/pinhole.service.d
    cat >"/etc/systemd/system/pinhole.service.d/$1.conf"
    systemctl daemon-reload
}
undrop() {
    rm -f "/etc/systemd/system/pinhole.service.d/$1.conf"
    systemctl daemon-reload
}

camera=replay0
echo "guest: $(systemctl --version | head -n 1), kernel $(uname -r), multi-user.target at $(cat "$ctl/t_ready") s"

# --- install -----------------------------------------------------------------------------
deb=$(find "$ctl" -maxdepth 1 -name "pinhole_*.deb" | head -n 1)
[[ -n $deb ]] || {
    bad "no pinhole_*.deb in the control directory"
    echo "0 passed, 1 failed"
    exit 1
}
if [[ -s $ctl/pre-install.sh ]]; then
    # A harness override (vm-test.sh --pre-notify), applied before dpkg starts the service.
    # shellcheck source=/dev/null
    . "$ctl/pre-install.sh"
fi
t0=$(uptime_s)
if dpkg -i "$deb" >"$ctl/dpkg.log" 2>&1; then
    ok "dpkg -i $(basename "$deb") ($(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { printf "%.1f", b - a }') s, which includes starting the service)"
else
    bad "dpkg -i failed: $(tail -n 5 "$ctl/dpkg.log")"
fi
if id pinhole >/dev/null 2>&1 && id -nG pinhole | grep -qw video; then
    ok "systemd-sysusers made the user pinhole, in groups: $(id -nG pinhole)"
else
    bad "user pinhole missing or not in video: $(id pinhole 2>&1)"
fi
[[ $(systemctl is-enabled pinhole.service 2>&1) == enabled ]] && ok "pinhole.service is enabled" ||
    bad "pinhole.service is $(systemctl is-enabled pinhole.service 2>&1), not enabled"

unit=/usr/lib/systemd/system/pinhole.service
out=$(systemd-analyze verify --man=no "$unit" 2>&1)
[[ -z $out ]] && ok "systemd-analyze verify $unit: clean" || bad "systemd-analyze verify: $out"
report=$(systemd-analyze security --offline=yes --no-pager "$unit" 2>&1)
sec=$(sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p' <<<"$report")
if [[ -n $sec ]] && awk -v s="$sec" 'BEGIN { exit !(s <= 2.0) }'; then
    ok "systemd-analyze security: exposure $sec (at most 2.0); open: $(grep '^✗' <<<"$report" | awk '{ printf "%s %s, ", $2, $NF }')"
else
    bad "systemd-analyze security: exposure '${sec:-?}', wanted at most 2.0"
fi

# --- started and READY -------------------------------------------------------------------
wait_for 60 up || true
state="$(prop ActiveState)/$(prop SubState)"
if [[ $state == active/running && $(prop Type) == "$expect_type" ]]; then
    ok "pinhole.service is active/running (Type=$(prop Type)); status: $(prop StatusText)"
else
    bad "pinhole.service is $state (Type=$(prop Type)): $(journalctl -u pinhole -n 15 --no-pager)"
fi
for d in /run/pinhole /run/pinhole/iceoryx2; do
    runtime="$(stat -c '%a %U:%G' "$d" 2>&1)"
    [[ $runtime == "3770 pinhole:pinhole" ]] && ok "$d is $runtime" ||
        bad "$d is '$runtime', wanted 3770 pinhole:pinhole"
done

# --- the camera modules' majors exist before the device policy is made ------------------
# DeviceAllow=char-video4linux/char-media are resolved from /proc/devices when the unit starts:
# the unit pulls in modprobe@videodev and modprobe@mc and starts after them.
after=$(prop After)
started_at=$(prop ExecMainStartTimestampMonotonic)
for m in videodev mc; do
    u=modprobe@$m.service
    ran=$(systemctl show -P ExecMainStartTimestampMonotonic "$u")
    if [[ $after == *"$u"* && $(systemctl show -P Wants pinhole.service) == *"$u"* ]] &&
        ((ran > 0 && ran <= started_at)); then
        ok "$u: wanted, ordered before pinhole and ran first ($(awk -v a="$ran" -v b="$started_at" 'BEGIN { printf "%.2f s before", (b - a) / 1e6 }'))"
    else
        bad "$u: After has it: $([[ $after == *"$u"* ]] && echo yes || echo no), ran at ${ran:-?} us, pinhole started at $started_at us"
    fi
done
majors=$(awk '$2 == "video4linux" || $2 == "media" { printf "%s %s, ", $2, $1 }' /proc/devices)
[[ $majors == *video4linux* && $majors == *media* ]] && ok "/proc/devices at the start: ${majors%, }" ||
    bad "/proc/devices lacks video4linux or media: '$majors'"

# --- frames reach a user in group pinhole ------------------------------------------------
id alice >/dev/null 2>&1 || useradd -G pinhole alice
subscriber=$(cat "$ctl/subscriber" 2>/dev/null || echo alice)
subscribe() { # subscribe LOG: 5 frames as $subscriber
    runuser -u "$subscriber" -- pinhole subscribe "$camera" --count 5 --timeout 60 >"$1" 2>&1
}
t0=$(uptime_s)
if subscribe "$ctl/subscribe-1.txt"; then
    ok "$subscriber (groups $(id -nG "$subscriber")) read 5 frames of $camera: $(tail -n 1 "$ctl/subscribe-1.txt")"
    info "time: first subscribe $(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { printf "%.1f", b - a }') s"
else
    bad "subscribe as $subscriber: $(tail -n 8 "$ctl/subscribe-1.txt")"
fi

# --- a lighter config: the rest runs at a frame rate TCG can keep ------------------------
# The packaged 1280x720 recording develops at about 1 fps in this VM. The remaining checks
# replay a 320x240 recording (made by vm-test.sh with `pinhole synth`) without undistortion,
# so that 30 frames before the stall take seconds, not half a minute.
config=$(cat "$ctl/config-path" 2>/dev/null || echo /etc/pinhole/pinhole.toml)
mkdir -p /srv/pinhole-test
cp -r "$ctl/small" /srv/pinhole-test/
cp "$ctl/light.toml" "$config"
systemctl restart pinhole.service
wait_for 60 up || true
if subscribe "$ctl/subscribe-light.txt"; then
    ok "edited $config, restarted: $(tail -n 1 "$ctl/subscribe-light.txt")"
else
    bad "subscribe with the light config: $(tail -n 8 "$ctl/subscribe-light.txt")"
fi

# --- reload ------------------------------------------------------------------------------
# What a reload visibly does: a camera added to the config starts publishing, and the one
# already running goes on in the same process.
c=$(cursor)
pid=$(prop MainPID)
cat "$ctl/reload-add.toml" >>"$config"
t0=$(uptime_s)
if systemctl reload pinhole.service; then
    took=$(awk -v a="$t0" -v b="$(uptime_s)" 'BEGIN { printf "%.1f", b - a }')
    sleep 1
    # The daemon's own lines about the reload (systemd's "Reloading ..." lines do not count).
    said=$(journal_since "$c" | grep -F "pinhole[$pid]:" | grep -i 'reload' | sed 's/^[^]]*\] [^ ]* [^ ]*: //')
    if [[ -n $said && $(prop MainPID) == "$pid" ]] && is_active; then
        ok "systemctl reload ($took s) applied in the same process: $(tail -n 2 <<<"$said" | cut -c1-200 | tr '\n' ' ')"
    else
        bad "reload: the daemon logged no reload line, or its process changed ($pid -> $(prop MainPID)): $(journal_since "$c" | tail -n 8)"
    fi
else
    bad "systemctl reload pinhole failed: $(journal_since "$c")"
fi
if subscribe "$ctl/subscribe-2.txt"; then
    ok "frames of $camera continue after the reload: $(tail -n 1 "$ctl/subscribe-2.txt")"
else
    bad "subscribe after reload: $(tail -n 8 "$ctl/subscribe-2.txt")"
fi
if camera=replay1 subscribe "$ctl/subscribe-added.txt"; then
    ok "the camera added by the reload publishes: $(tail -n 1 "$ctl/subscribe-added.txt")"
else
    bad "subscribe to the camera added by the reload: $(tail -n 8 "$ctl/subscribe-added.txt")"
fi

# --- a refused reload fails `systemctl reload`; the running config stays -----------------
# ExecReload=pinhole reload waits for the daemon's answer and exits non-zero on a refusal.
cp "$config" "$ctl/good.toml"
refused() { # refused WHAT: systemctl reload must fail, the same process go on with replay1
    local c pid said
    c=$(cursor)
    pid=$(prop MainPID)
    if systemctl reload pinhole.service 2>"$ctl/reload-refused.txt"; then
        bad "systemctl reload returned 0 for $1"
        return
    fi
    said=$(journal_since "$c" | grep -E 'reload [0-9]+ refused|reload refused' | tail -n 1 | sed 's/^[^]]*\] [^ ]* [^ ]*: //' | cut -c1-220)
    if [[ $(prop MainPID) == "$pid" ]] && is_active && [[ -n $said ]] &&
        camera=replay1 subscribe "$ctl/subscribe-refused.txt"; then
        ok "systemctl reload failed ($(tr '\n' ' ' <"$ctl/reload-refused.txt" | cut -c1-80)) for $1; same process, replay1 still publishes; the daemon said: $said"
    else
        bad "after the refused reload ($1): pid $pid -> $(prop MainPID), $(prop ActiveState), said '$said': $(tail -n 3 "$ctl/subscribe-refused.txt" 2>/dev/null)"
    fi
}
printf '[isp]\ndemosaic = "magic"\n' >>"$config"
refused "a config that does not load"
cp "$ctl/light.toml" "$config"
sed 's#"/srv/pinhole-test/small"#"/srv/pinhole-test/missing"#' "$ctl/reload-add.toml" >>"$config"
refused "replay1 pointed at a missing recording"
cp "$ctl/good.toml" "$config"
if out=$(systemctl reload pinhole.service 2>&1); then
    ok "systemctl reload of the good config again returns 0"
else
    bad "systemctl reload of the good config failed: $out"
fi

# --- one stalled camera does not stop the watchdog ----------------------------------------
# replay1's first graph stops making progress after 30 frames: the daemon restarts that graph,
# replay0 goes on, and the watchdog (3 s) is still pinged: no restart of the service.
restarts0=$(prop NRestarts)
c=$(cursor)
dropin stall <<'EOF'
[Service]
Environment=PINHOLE_TEST_STALL_AFTER_FRAMES=30 PINHOLE_TEST_STALL_CAMERAS=replay1
WatchdogSec=3s
EOF
systemctl restart pinhole.service
pid=$(prop MainPID)
again() { journalctl -u pinhole.service --no-pager -o cat --after-cursor="$c" CAMERA=replay1 | grep -q 'publishing again'; }
if wait_for 120 again; then
    # Two watchdog periods more: a withheld ping would have had the service killed by then.
    sleep 6
    st=$(journalctl -u pinhole.service --no-pager -o cat --after-cursor="$c" CAMERA=replay1 | grep -m 1 'stalled:' | cut -c1-160)
    if [[ $(prop NRestarts) == "$restarts0" && $(prop MainPID) == "$pid" ]] && is_active &&
        ! journal_since "$c" | grep -q 'Watchdog timeout' && subscribe "$ctl/subscribe-stall.txt"; then
        ok "one stalled camera: reported and restarted, no watchdog kill (NRestarts $restarts0), replay0 publishes; replay1 said: $st"
    else
        bad "one stalled camera: NRestarts $restarts0 -> $(prop NRestarts), pid $pid -> $(prop MainPID): $(journal_since "$c" | tail -n 10)"
    fi
else
    bad "replay1 never published again after its stall: $(journal_since "$c" | tail -n 15)"
fi
undrop stall

# --- a hung daemon (its band workers) is killed by the watchdog and restarted ---------------
restarts0=$(prop NRestarts)
c=$(cursor)
dropin hang <<'EOF'
[Service]
Environment=PINHOLE_TEST_HANG_BANDS_AFTER_FRAMES=30
WatchdogSec=3s
EOF
systemctl restart pinhole.service
t_start=$(uptime_s)
# Done when restarted and active again, or when it failed for good (start limit hit).
restarted() { { (($(prop NRestarts) > restarts0)) && is_active; } || [[ $(prop ActiveState) == failed ]]; }
if wait_for 180 restarted && is_active; then
    log=$(journal_since "$c")
    wd=$(grep -m 1 'Watchdog timeout' <<<"$log")
    if [[ -n $wd ]]; then
        t_wd=$(sed -n 's/^\[ *\([0-9.]*\)\].*/\1/p' <<<"$wd")
        # ActiveEnterTimestampMonotonic: when the restarted service became active (READY).
        t_up=$(awk -v us="$(prop ActiveEnterTimestampMonotonic)" 'BEGIN { printf "%.2f", us / 1e6 }')
        # The daemon's own "the band workers have not answered ..." line, logged when it
        # stops pinging (a probe unanswered for 5 s).
        st=$(grep -m 1 'band workers have not answered' <<<"$log")
        t_st=$(sed -n 's/^\[ *\([0-9.]*\)\].*/\1/p' <<<"$st")
        ok "watchdog: ${wd#*\]: }; NRestarts $restarts0 -> $(prop NRestarts)"
        [[ -n $st ]] && info "the daemon said: ${st#*\]: }"
        info "time: restart with the stall hook to watchdog kill $(awk -v a="$t_start" -v b="$t_wd" 'BEGIN { printf "%.1f", b - a }') s (30 frames, the 5 s probe deadline, then WatchdogSec=3s)"
        info "time: hang reported -> watchdog kill $(awk -v a="${t_st:-nan}" -v b="$t_wd" 'BEGIN { printf "%.1f", b - a }') s, watchdog kill -> active again $(awk -v a="$t_wd" -v b="$t_up" 'BEGIN { printf "%.1f", b - a }') s (RestartSec=2s + start to READY), hang reported -> active again $(awk -v a="${t_st:-nan}" -v b="$t_up" 'BEGIN { printf "%.1f", b - a }') s"
    else
        bad "restarted, but no 'Watchdog timeout' in the journal: $log"
    fi
else
    bad "no watchdog restart within 180 s: NRestarts $(prop NRestarts), $(prop ActiveState): $(journal_since "$c" | tail -n 15)"
fi
undrop hang
systemctl restart pinhole.service
wait_for 60 up && ok "active again without the stall hook" || bad "not active after removing the stall hook"

if subscribe "$ctl/subscribe-3.txt"; then
    ok "frames after the restarts: $(tail -n 1 "$ctl/subscribe-3.txt")"
else
    bad "subscribe after the restarts: $(tail -n 8 "$ctl/subscribe-3.txt")"
fi

# --- a camera through the sandbox (DeviceAllow=char-video4linux, group video) -------------
# vivid, the kernel's virtual camera, is /dev/video0 here (loaded by the initramfs).
if [[ -c /dev/video0 ]]; then
    # What udev's 50-udev-default.rules does on a real box (this VM runs no udev).
    chgrp video /dev/video* /dev/media* 2>/dev/null
    chmod 0660 /dev/video* /dev/media* 2>/dev/null
    cp "$ctl/camera.toml" "$config"
    systemctl restart pinhole.service
    wait_for 60 up front || true
    if camera=front subscribe "$ctl/subscribe-camera.txt"; then
        ok "the V4L2 camera front ($(stat -c '%U:%G %a' /dev/video0) /dev/video0) publishes through the sandbox: $(tail -n 1 "$ctl/subscribe-camera.txt")"
    else
        bad "subscribe to the V4L2 camera: $(tail -n 8 "$ctl/subscribe-camera.txt"); $(journalctl -u pinhole -n 8 --no-pager)"
    fi
else
    bad "no /dev/video0 in the VM (vivid not loaded)"
fi

# --- the sandbox kills nothing; a clean stop ---------------------------------------------
systemctl stop pinhole.service
result="Result=$(prop Result) ExecMainCode=$(prop ExecMainCode) ExecMainStatus=$(prop ExecMainStatus)"
# ExecMainCode 1 is CLD_EXITED: the process exited by itself (SIGTERM handled), not killed.
[[ $result == "Result=success ExecMainCode=1 ExecMainStatus=0" ]] && ok "clean stop: $result" ||
    bad "stop: $result: $(journalctl -u pinhole -n 10 --no-pager)"
sys=$(journalctl -b --no-pager | grep -E 'SIGSYS|status=31/SYS|signal=SYS|type=1326|seccomp' || true)
[[ -z $sys ]] && ok "no seccomp kill (SIGSYS) in the journal" || bad "seccomp: $sys"

echo "$passed passed, $failed failed"
((failed == 0))
