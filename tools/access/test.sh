#!/usr/bin/env bash
# Who can read the daemon's frames, tested with real users (issues 18 and 19).
#
# User `pinhole` runs `pinhole run` on a bundled recording with the packaged layout
# (/run/pinhole/iceoryx2, pinhole:pinhole 2770, nothing configured anywhere); `alice` (in group
# pinhole) reads frames and camera_info; `mallory` (not in it) is refused with a clear message,
# cannot publish fake frames, and squatting everything she can before the daemon starts does not
# stop it; alice, inside the group, can neither alter the daemon's frames and files nor make
# it open a link she planted (share::storage). Then the daemon is SIGKILLed under a reconnecting `pinhole subscribe` of alice's, and
# finally the fallback without /run/pinhole (each user's own /dev/shm/pinhole-<uid>) is covered.
# The C and C++ bindings' test programs (capi/tests) run as alice and mallory too: equal bytes
# to examples/dump_frames, through a SIGKILL and restart, refused with the group's name.
#
# Run as root (CI does). It works in a private mount namespace with its own /run, /tmp and
# /dev/shm, so it neither sees nor leaves anything on the machine; the users it adds (marked
# with the comment below) are removed at the end, and a re-run first removes any a failed run
# left behind.
set -euo pipefail
cd "$(dirname "$0")/../.."
MARK="pinhole access test"

if [[ $(id -u) != 0 ]]; then
    echo "tools/access/test.sh: run as root (it adds the users pinhole, alice and mallory)" >&2
    exit 1
fi

if [[ -z ${PINHOLE_ACCESS_INNER:-} ]]; then
    step() { printf '\n--- %s\n' "$1"; }
    step "build pinhole and examples/access_probe"
    cargo build --bin pinhole --example access_probe
    step "build examples/dump_frames, libpinhole (capi) and the C and C++ test programs"
    cargo build --example dump_frames
    cargo build -p pinhole-capi
    mkdir -p target/access-capi
    install -m 644 target/debug/libpinhole.so target/access-capi/
    # rpath $ORIGIN: the programs find the libpinhole.so installed next to them.
    cc -std=c11 -O2 -Wall -Wextra -Werror -Iinclude capi/tests/c/pinhole_test.c \
        -Ltarget/access-capi -lpinhole -lpthread -Wl,-rpath,'$ORIGIN' -o target/access-capi/capi_c
    c++ -std=c++17 -O2 -Wall -Wextra -Werror -Iinclude capi/tests/cpp/pinhole_test.cpp \
        -Ltarget/access-capi -lpinhole -Wl,-rpath,'$ORIGIN' -o target/access-capi/capi_cpp
    step "build the Python package for the users (numpy, pytest and pinhole into target/access-python)"
    # The users cannot run root's Python (under /root); they run Debian's /usr/bin/python3 (the
    # same CPython 3.11) with these in PYTHONPATH, and examples/dump_frames as the tests' reference.
    cargo build --example dump_frames
    rm -rf target/access-python
    python3 -m pip wheel -q --no-deps -w target/access-python/wheel ./python
    python3 -m pip install -q --root-user-action=ignore --target target/access-python/lib \
        numpy pytest target/access-python/wheel/pinhole-*.whl
    if ! unshare --mount --propagation private true 2>/dev/null; then
        echo "tools/access/test.sh: needs a private mount namespace (unshare --mount, CAP_SYS_ADMIN)" \
            "so it can give the test its own /run, /tmp and /dev/shm; not run" >&2
        exit 1
    fi
    export PINHOLE_ACCESS_INNER=1
    exec unshare --mount --propagation private "$0" "$@"
fi

mount -t tmpfs -o mode=1777 tmpfs /dev/shm
mount -t tmpfs -o mode=1777 tmpfs /tmp
mount -t tmpfs -o mode=755 tmpfs /run
unset PINHOLE_IPC_ROOT

fails=0
pass() { printf '  ok    %s\n' "$1"; }
fail() { printf '  FAIL  %s\n' "$1"; fails=$((fails + 1)); }
step() { printf '\n--- %s\n' "$1"; }
check() { # check NAME COMMAND...: passes when the command succeeds
    local name=$1
    shift
    if "$@"; then pass "$name"; else fail "$name"; fi
}

remove_users() {
    local u p
    for u in alice mallory pinhole; do
        if getent passwd "$u" | cut -d: -f5 | grep -qx "$MARK"; then
            # Only this script runs programs as these users: end what a failed run left.
            for p in $(ps -o pid= -u "$u"); do kill -9 "$p" 2>/dev/null || true; done
            sleep 0.2
            userdel "$u" || echo "could not remove user $u" >&2
        fi
    done
    if [[ -f /etc/group ]] && getent group pinhole >/dev/null && [[ -z $(getent group pinhole | cut -d: -f4) ]] \
        && ! getent passwd | cut -d: -f4 | grep -qx "$(getent group pinhole | cut -d: -f3)"; then
        groupdel pinhole 2>/dev/null || true
    fi
}

pids=()
cleanup() {
    for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; done
    wait 2>/dev/null || true
    remove_users
}
trap cleanup EXIT

step "users"
remove_users
getent group pinhole >/dev/null || groupadd pinhole
for u in pinhole alice mallory; do
    if getent passwd "$u" >/dev/null; then
        echo "user $u exists and is not ours (comment is not '$MARK'): refusing to touch it" >&2
        exit 1
    fi
done
useradd -M -N -g pinhole -c "$MARK" -s /usr/sbin/nologin pinhole
useradd -M -N -g users -G pinhole -c "$MARK" -s /usr/sbin/nologin alice
useradd -M -N -g users -c "$MARK" -s /usr/sbin/nologin mallory
echo "pinhole: $(id pinhole)"
echo "alice:   $(id alice)"
echo "mallory: $(id mallory)"
pinhole_uid=$(id -u pinhole)

work=$(mktemp -d /tmp/pinhole-access.XXXXXX)
chmod 755 "$work"
install -m 755 target/debug/pinhole target/debug/examples/access_probe target/debug/examples/dump_frames \
    target/access-capi/capi_c target/access-capi/capi_cpp "$work/"
install -m 644 target/access-capi/libpinhole.so "$work/"
cp -r recordings/synth-720p-rggb12 "$work/rec"
chmod -R a+rX "$work/rec"
cat >"$work/daemon.toml" <<EOF
[source]
path = "$work/rec"
pacing = "fixed"
rate = 20.0
loop = true

[publish]
enabled = true
camera = "cam0"
EOF
chmod 644 "$work/daemon.toml"
bin=$work/pinhole
probe=$work/access_probe
# "${as_USER[@]}" CMD...: CMD as USER with USER's groups. setpriv execs (runuser forks and stays
# the parent), so $! of a background command is the command's own pid and a kill reaches it.
as_user() { echo setpriv "--reuid=$1" "--regid=$(id -g "$1")" --init-groups env -u PINHOLE_IPC_ROOT; }
read -ra as_pinhole <<<"$(as_user pinhole)"
read -ra as_alice <<<"$(as_user alice)"
read -ra as_mallory <<<"$(as_user mallory)"

# wait_for FILE TEXT: up to 120 s for TEXT to appear in FILE
wait_for() {
    local i
    for ((i = 0; i < 1200; i++)); do
        grep -q -- "$2" "$1" 2>/dev/null && return 0
        sleep 0.1
    done
    echo "    (no '$2' in $1:)"; sed 's/^/    | /' "$1" || true
    return 1
}

start_daemon() { # start_daemon LOG: as user pinhole, in the background; sets $daemon
    "${as_pinhole[@]}" "$bin" run --config "$work/daemon.toml" >"$1" 2>&1 &
    daemon=$!
    pids+=("$daemon")
}

step "packaged layout: /run/pinhole/iceoryx2 pinhole:pinhole 2770"
install -d -o pinhole -g pinhole -m 0755 /run/pinhole
install -d -o pinhole -g pinhole -m 2770 /run/pinhole/iceoryx2
ls -ld /run/pinhole /run/pinhole/iceoryx2

step "mallory squats before the daemon starts"
"${as_mallory[@]}" "$probe" squat cam0 "/dev/shm/pinhole-$pinhole_uid" >"$work/squat.log" 2>&1 &
pids+=($!)
check "squatter ready" wait_for "$work/squat.log" SQUATTING
sed 's/^/    | /' "$work/squat.log"
check "mallory cannot create pinhole's services" grep -q "NOT SQUATTED pinhole services:.*group \`pinhole\`" "$work/squat.log"
check "mallory has nothing in /run/pinhole/iceoryx2" test -z "$(find /run/pinhole/iceoryx2 -user mallory)"

step "daemon (user pinhole) comes up anyway"
start_daemon "$work/daemon1.log"
check "alice reads camera_info and frames" \
    bash -c "runuser -u alice -- '$probe' subscribe cam0 5 120 >'$work/alice.log' 2>&1"
sed 's/^/    | /' "$work/alice.log"
check "alice got camera_info" grep -q "^INFO 1280x720" "$work/alice.log"
check "alice got 5 frames" grep -q "^FRAMES 5 " "$work/alice.log"
check "alice: pinhole subscribe --count 3" \
    bash -c "runuser -u alice -- '$bin' subscribe cam0 --count 3 --no-reconnect >'$work/alice-cli.log' 2>&1"
check "alice: pinhole cameras lists cam0 as live" \
    bash -c "runuser -u alice -- '$bin' cameras | grep -E '^cam0 +(live|streaming|starting)'"
echo "    daemon's files (the directory's mode is the only gate):"
find /run/pinhole/iceoryx2 -maxdepth 2 | head -12 | xargs ls -ld | sed 's/^/    | /'
check "daemon keeps nothing in /dev/shm" test -z "$(find /dev/shm -user pinhole)"
check "daemon keeps nothing in /tmp" test -z "$(find /tmp -user pinhole)"

step "C and C++ bindings (capi/tests/c, capi/tests/cpp): alice reads, mallory is refused"
# Equal bytes and camera model to examples/dump_frames run as alice, for the same sequences;
# then reading on through a SIGKILL and restart of the daemon (which later steps keep using).
for d in capi-rust capi-c capi-cpp; do install -d -o alice -m 755 "$work/$d"; done
"${as_alice[@]}" "$work/dump_frames" cam0 100000 "$work/capi-rust" >"$work/capi-rust.log" 2>&1 &
capi_ref=$!
pids+=("$capi_ref")
check "alice's dump_frames is receiving" wait_for "$work/capi-rust.log" "^FRAME "
check "alice: the C program reads 5 frames" \
    bash -c "runuser -u alice -- '$work/capi_c' dump cam0 5 '$work/capi-c' >'$work/capi-c.log' 2>&1"
check "alice: the C++ program reads 5 frames" \
    bash -c "runuser -u alice -- '$work/capi_cpp' dump cam0 5 '$work/capi-cpp' >'$work/capi-cpp.log' 2>&1"
kill -9 "$capi_ref" 2>/dev/null || true
wait "$capi_ref" 2>/dev/null || true
same_frames() { # same_frames DIR LOG: every frame in LOG that dump_frames also got is byte-equal
    local first seq n=0
    first=$(awk '/^FRAME /{print $2; exit}' "$work/capi-rust.log")
    for seq in $(awk '/^FRAME /{print $2}' "$work/$2"); do
        ((seq < first)) && continue
        grep -q "^FRAME $seq " "$work/capi-rust.log" || { echo "    frame $seq: not received by dump_frames"; return 1; }
        cmp -s "$work/capi-rust/$seq.rgb" "$work/$1/$seq.rgb" || { echo "    frame $seq differs"; return 1; }
        n=$((n + 1))
    done
    echo "    $1: $n frames equal to dump_frames'"
    ((n >= 3))
}
same_model() { # same_model DIR: camera_info.txt equal to dump_frames' (numbers as doubles)
    awk 'NR == FNR { ref[$1] = $0; next }
        { split(ref[$1], r, " "); if (length(r) != NF) bad = 1
          for (i = 2; i <= NF; i++) if (($1 ~ /^[KDRP]$/) ? (r[i] + 0 != $i + 0) : (r[i] != $i)) bad = 1 }
        END { exit bad }' "$work/capi-rust/camera_info.txt" "$work/$1/camera_info.txt"
}
check "C frames are dump_frames' bytes" same_frames capi-c capi-c.log
check "C++ frames are dump_frames' bytes" same_frames capi-cpp capi-cpp.log
check "C camera model is dump_frames'" same_model capi-c
check "C++ camera model is dump_frames'" same_model capi-cpp
"${as_alice[@]}" "$work/capi_c" reconnect cam0 3 >"$work/capi-c-reconnect.log" 2>&1 &
capi_c=$!
"${as_alice[@]}" "$work/capi_cpp" reconnect cam0 3 >"$work/capi-cpp-reconnect.log" 2>&1 &
capi_cpp=$!
pids+=("$capi_c" "$capi_cpp")
check "alice's C reader is receiving" wait_for "$work/capi-c-reconnect.log" "^READY"
check "alice's C++ reader is receiving" wait_for "$work/capi-cpp-reconnect.log" "^READY"
kill -9 "$daemon"
wait "$daemon" 2>/dev/null || true
check "the C reader sees the daemon gone" wait_for "$work/capi-c-reconnect.log" "^GONE"
check "the C++ reader sees the daemon gone" wait_for "$work/capi-cpp-reconnect.log" "^GONE"
start_daemon "$work/daemon1b.log"
check "the C reader reads the restarted daemon's frames" wait "$capi_c"
check "the C++ reader reads the restarted daemon's frames" wait "$capi_cpp"
grep -hE "^(GONE|BACK|RECONNECTED|FAIL)" "$work/capi-c-reconnect.log" "$work/capi-cpp-reconnect.log" | sed 's/^/    | /'
set +e
"${as_mallory[@]}" "$work/capi_c" denied cam0 >"$work/capi-m-c.log" 2>&1
rc_capi_c=$?
"${as_mallory[@]}" "$work/capi_cpp" denied cam0 >"$work/capi-m-cpp.log" 2>&1
rc_capi_cpp=$?
set -e
sed 's/^/    | /' "$work/capi-m-c.log" "$work/capi-m-cpp.log"
check "mallory's C program gets PINHOLE_ERR_ACCESS_DENIED naming group pinhole" \
    bash -c "test $rc_capi_c = 0 && grep -q 'ACCESS_DENIED.*group \`pinhole\`' '$work/capi-m-c.log'"
check "mallory's C++ program gets PINHOLE_ERR_ACCESS_DENIED naming group pinhole" \
    bash -c "test $rc_capi_cpp = 0 && grep -q 'ACCESS_DENIED.*group \`pinhole\`' '$work/capi-m-cpp.log'"
step "python: alice's pytest suite, alice's reader across kill -9 and restart, mallory refused"
# The pinhole package (python/) as the users: the suite against the running daemon
# (PINHOLE_TEST_CAMERA: it starts and restarts nothing), then examples/python/subscribe.py of
# alice's through a SIGKILL and a restart of the daemon, then mallory's.
cp -r target/access-python/lib "$work/pylib"
cp -r python/tests "$work/pytests"
cp examples/python/subscribe.py "$work/"
install -m 755 target/debug/examples/dump_frames "$work/"
chmod -R a+rX "$work/pylib" "$work/pytests" "$work/subscribe.py"
py_env=(env HOME=/tmp "PYTHONPATH=$work/pylib" PYTHONDONTWRITEBYTECODE=1)
# From $work: the checkout's own path may lie under the /tmp this namespace replaced (CI clones
# there), and pytest changes back into its starting directory.
check "alice: python/tests against cam0 (PINHOLE_TEST_CAMERA)" \
    bash -c "cd '$work' && ${as_alice[*]} ${py_env[*]} PINHOLE_TEST_CAMERA=cam0 PINHOLE_DUMP_FRAMES='$work/dump_frames' \
        /usr/bin/python3 -m pytest -p no:cacheprovider -q '$work/pytests' >'$work/alice-pytest.log' 2>&1"
tail -3 "$work/alice-pytest.log" | sed 's/^/    | /'
"${as_alice[@]}" "${py_env[@]}" /usr/bin/python3 "$work/subscribe.py" cam0 60 >"$work/alice-py.log" 2>&1 &
pysub=$!
pids+=("$pysub")
check "alice's python reader is receiving" wait_for "$work/alice-py.log" "^seq"
kill -9 "$daemon"
wait "$daemon" 2>/dev/null || true
check "alice's python reader waits for the daemon" wait_for "$work/alice-py.log" "^waiting"
start_daemon "$work/daemon-py.log"
check "alice's python frames resume" wait_for "$work/alice-py.log" "daemon back"
check "alice's python reader finishes its 60 frames" wait "$pysub"
grep -E "^(camera_info|waiting|FRAMES)|daemon back" "$work/alice-py.log" | sort | uniq -c | sed 's/^/    | /' || true
set +e
"${as_mallory[@]}" "${py_env[@]}" /usr/bin/python3 "$work/subscribe.py" cam0 1 >"$work/m-py.log" 2>&1
rc_mpy=$?
"${as_mallory[@]}" "${py_env[@]}" /usr/bin/python3 -c '
import pinhole
try:
    pinhole.Subscriber("cam0")
except pinhole.AccessDenied as e:
    print("AccessDenied:", e)
' >"$work/m-py-exc.log" 2>&1
set -e
sed 's/^/    | m-py: /' "$work/m-py.log" "$work/m-py-exc.log"
check "mallory's python reader is refused" test "$rc_mpy" != 0
check "its message names the group to join" grep -q "group \`pinhole\`" "$work/m-py.log"
check "the exception is pinhole.AccessDenied" grep -q "^AccessDenied: .*group \`pinhole\`" "$work/m-py-exc.log"

step "mallory (not in group pinhole)"
set +e
"${as_mallory[@]}" "$probe" subscribe cam0 1 1 >"$work/m-sub.log" 2>&1
rc_sub=$?
"${as_mallory[@]}" "$probe" publish cam0 >"$work/m-pub.log" 2>&1 &
mpub=$!
pids+=("$mpub")
sleep 2
kill -0 "$mpub" 2>/dev/null && mpub_alive=1 || mpub_alive=0
wait "$mpub" 2>/dev/null
rc_pub=$?
"${as_mallory[@]}" "$bin" subscribe cam0 --count 1 >"$work/m-cli.log" 2>&1
rc_cli=$?
"${as_mallory[@]}" "$bin" cameras >"$work/m-cameras.log" 2>&1
rc_cameras=$?
set -e
for f in m-sub m-pub m-cli m-cameras; do sed "s/^/    | $f: /" "$work/$f.log"; done
check "mallory's subscriber is refused (exit 3)" test "$rc_sub" = 3
check "the message names the group to join" grep -q "add the user to group \`pinhole\`" "$work/m-sub.log"
check "the message is one line" test "$(wc -l <"$work/m-sub.log")" = 1
check "mallory cannot publish (refused, exit 3)" test "$mpub_alive$rc_pub" = 03
check "pinhole subscribe tells mallory which group" grep -q "group \`pinhole\`" "$work/m-cli.log"
check "pinhole cameras tells mallory which group" grep -q "group \`pinhole\`" "$work/m-cameras.log"
check "pinhole subscribe and cameras fail for mallory" test "$rc_cli$rc_cameras" != 00
check "alice still gets the daemon's frames (not mallory's 0xEE)" \
    bash -c "runuser -u alice -- '$probe' subscribe cam0 3 30 | grep -q '^FRAMES 3 '"

step "alice (in the group) attacks the daemon's files"
install -d -o alice -m 0755 "$work/attack"
"${as_alice[@]}" "$probe" attack cam0 "$work/attack" >"$work/attack.log" 2>&1 || true
sed 's/^/    | /' "$work/attack.log"
check "the attack ran to its end" grep -q "^DONE" "$work/attack.log"
check "nothing alice tried was allowed" bash -c "! grep -q '^ALLOWED' '$work/attack.log'"
check "alice cannot write a frame" grep -q "^REFUSED open .* for writing (write a frame)" "$work/attack.log"
check "alice cannot truncate a segment" grep -q "^REFUSED truncate " "$work/attack.log"
check "alice cannot map a segment writable" grep -q "^REFUSED map .* writable" "$work/attack.log"
check "alice cannot remove or replace a segment" \
    bash -c "grep -q '^REFUSED remove ' '$work/attack.log' && grep -q '^REFUSED replace .* with a link' '$work/attack.log'"
check "alice cannot create services or publish" \
    bash -c "grep -q '^REFUSED create a file in services/' '$work/attack.log' && grep -q '^REFUSED publish a camera: only user \`pinhole\`' '$work/attack.log'"
check "alice planted links in place of her connection and her socket" \
    bash -c "grep -q '^PLANTED .*\\.connection -> ' '$work/attack.log' && grep -q '^PLANTED .*\\.event -> ' '$work/attack.log'"
check "the daemon's notifier did not follow the socket link" grep -q "^NOT NOTIFIED THROUGH LINK" "$work/attack.log"
check "the daemon mapped none of the link targets" bash -c "! grep -q '$work/attack' /proc/$daemon/maps"
check "the daemon goes on" kill -0 "$daemon"
check "alice's reader still gets frames" \
    bash -c "runuser -u alice -- '$probe' subscribe cam0 3 30 | grep -q '^FRAMES 3 '"
check "the daemon did not panic" bash -c "! cat '$work'/daemon*.log | grep -qi panick"

step "daemon SIGKILLed and restarted under alice's pinhole subscribe"
"${as_alice[@]}" "$bin" subscribe cam0 --count 60 --timeout 60 >"$work/alice-reconnect.log" 2>&1 &
sub=$!
pids+=("$sub")
check "alice's subscriber is receiving" wait_for "$work/alice-reconnect.log" "^seq"
kill -9 "$daemon"
wait "$daemon" 2>/dev/null || true
check "alice sees the daemon gone" wait_for "$work/alice-reconnect.log" "daemon gone"
start_daemon "$work/daemon2.log"
check "alice's frames resume" wait_for "$work/alice-reconnect.log" "daemon back"
check "alice's subscriber finishes its 60 frames" wait "$sub"
grep -E "gone|back" "$work/alice-reconnect.log" | sed 's/^/    | /'

step "fallback without /run/pinhole: each user's own /dev/shm/pinhole-<uid>"
kill -TERM "$daemon"
wait "$daemon" 2>/dev/null || true
rm -rf /run/pinhole
set +e
"${as_pinhole[@]}" "$bin" run --config "$work/daemon.toml" >"$work/daemon3.log" 2>&1 &
d3=$!
pids+=("$d3")
sleep 5
kill -0 "$d3" 2>/dev/null && d3_alive=1 || d3_alive=0
set -e
sed 's/^/    | /' "$work/daemon3.log" | tail -3
check "mallory's /dev/shm/pinhole-$pinhole_uid makes the daemon refuse with a clear message" \
    bash -c "test $d3_alive = 0 && grep -q 'not to this user alone' '$work/daemon3.log'"
kill -9 "${pids[@]}" 2>/dev/null || true
rm -rf "/dev/shm/pinhole-$pinhole_uid"
start_daemon "$work/daemon4.log"
check "pinhole's own session still works (pinhole subscribes)" \
    bash -c "runuser -u pinhole -- '$probe' subscribe cam0 3 120 | grep -q '^FRAMES 3 '"
ls -ld "/dev/shm/pinhole-$pinhole_uid" | sed 's/^/    | /'
set +e
"${as_alice[@]}" "$probe" subscribe cam0 1 2 >"$work/alice-fallback.log" 2>&1
set -e
sed 's/^/    | /' "$work/alice-fallback.log"
check "alice does not see pinhole's private daemon" grep -q "no camera \`cam0\`" "$work/alice-fallback.log"
check "nothing under stock iceoryx2's /tmp/iceoryx2 belongs to pinhole" test -z "$(find /tmp/iceoryx2 -user pinhole 2>/dev/null)"
echo "    stock iceoryx2's /tmp/iceoryx2 is whoever made it first (here mallory's squatter):"
ls -ld /tmp/iceoryx2 2>/dev/null | sed 's/^/    | /' || true

echo
if ((fails > 0)); then
    echo "tools/access/test.sh: $fails check(s) failed"
    exit 1
fi
echo "tools/access/test.sh: all checks passed"
