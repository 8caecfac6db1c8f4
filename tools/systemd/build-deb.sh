#!/usr/bin/env bash
# shellcheck disable=SC2015 # "A && ok || bad": ok never fails
# Build the Debian package with cargo-deb (release build, --features full (v4l2, ros2) as Cargo.toml's
# [package.metadata.deb] says), after the C library of the capi crate, and check what is in it:
# the files, the conffile, the maintainer scripts and what they do, the C library's symbols and
# that the packaged examples build with its headers, library and pkg-config file. Installs
# cargo-deb first when it is missing (`cargo install`).
#
# usage: build-deb.sh [--print-path] [--no-build DEB]
#   --print-path   print only the .deb's path on stdout (the build's and the checks' output go
#                  to stderr); vm-test.sh uses it
#   --no-build DEB check DEB instead of building one
# Environment: PINHOLE_DEB_PROFILE (default release), the cargo profile the binary comes from.
# CI packages the dev build the vivid step made (`dev`: the same code with debug assertions on,
# so no second, optimised build of everything; cargo-deb warns that it is meant for releases).
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/../.." && pwd)
cd "$repo"

print_path=0 deb=""
while [[ $# -gt 0 ]]; do
    case $1 in
        --print-path) print_path=1 && shift ;;
        --no-build) deb=${2?--no-build needs a .deb} && shift 2 ;;
        *) echo "usage: build-deb.sh [--print-path] [--no-build DEB]" >&2 && exit 2 ;;
    esac
done
# With --print-path everything but the path goes to stderr.
if [[ $print_path == 1 ]]; then exec 3>&1 1>&2; else exec 3>/dev/null; fi

need() {
    command -v "$1" >/dev/null 2>&1 ||
        { echo "build-deb: '$1' not found: install it with 'apt-get install --no-install-recommends $2'" >&2 && exit 1; }
}
need dpkg-deb dpkg
need dpkg-shlibdeps dpkg-dev

if [[ -z $deb ]]; then
    if ! cargo deb --version >/dev/null 2>&1; then
        echo "== installing cargo-deb (cargo install cargo-deb --version 3.8.0 --locked)"
        cargo install cargo-deb --version 3.8.0 --locked
    fi
    profile=${PINHOLE_DEB_PROFILE:-release}
    # cargo deb builds the default member only; the C library it packages is the capi crate's.
    echo "== cargo build -p pinhole-capi --profile $profile (libpinhole.so, libpinhole.a)"
    cargo build -p pinhole-capi --profile "$profile" >&2
    echo "== cargo deb --strip --profile $profile (--features full; the debug info stays out of the package)"
    # Through a file, not `tee /dev/stderr`: opening /dev/stderr anew truncates a log file that
    # stderr is redirected to (CI's own log lost everything before this step that way).
    log=$(mktemp)
    cargo deb --strip --profile "$profile" 2>&1 | tee "$log" >&2
    out=$(tail -n 1 "$log")
    rm -f "$log"
    deb=$(printf '%s\n' "$out" | grep -E '\.deb$' | tail -n 1)
    [[ -s $deb ]] || { echo "build-deb: cargo deb made no .deb (last line: $out)" >&2 && exit 1; }
fi

failures=0
ok() { printf 'ok   - %s\n' "$*"; }
bad() {
    printf 'FAIL - %s\n' "$*"
    failures=$((failures + 1))
}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
dpkg-deb -c "$deb" | awk '{ print $NF }' | sed 's#^\./#/#' >"$tmp/files"
dpkg-deb -e "$deb" "$tmp/control"

for f in /usr/bin/pinhole /usr/lib/systemd/system/pinhole.service /usr/lib/sysusers.d/pinhole.conf \
    /etc/pinhole/pinhole.toml /usr/share/pinhole/recordings/synth-720p-rggb12/recording.toml \
    /usr/share/pinhole/recordings/synth-720p-rggb12/frame_000.dng \
    /usr/share/pinhole/recordings/synth-720p-rggb12/camera_info.yaml \
    /usr/share/doc/pinhole/pinhole.toml.example \
    /usr/lib/libpinhole.so /usr/lib/libpinhole.a /usr/include/pinhole.h /usr/include/pinhole.hpp \
    /usr/lib/pkgconfig/pinhole.pc; do
    grep -qxF "$f" "$tmp/files" && ok "has $f" || bad "missing $f"
done
# Every frame the packaged recording lists is in the package.
rec=/usr/share/pinhole/recordings/synth-720p-rggb12
# shellcheck disable=SC2013 # file names without spaces, one a word
for f in $(sed -n 's/^file = "\(.*\)"/\1/p' recordings/synth-720p-rggb12/recording.toml); do
    grep -qxF "$rec/$f" "$tmp/files" || bad "the recording lists $f, the package lacks it"
done
[[ $(cat "$tmp/control/conffiles" 2>/dev/null) == *"/etc/pinhole/pinhole.toml"* ]] &&
    ok "conffiles: $(tr '\n' ' ' <"$tmp/control/conffiles")" || bad "/etc/pinhole/pinhole.toml is not a conffile"
for s in postinst prerm postrm; do
    [[ -x $tmp/control/$s ]] && ok "maintainer script $s" || bad "no maintainer script $s"
done
post=$tmp/control/postinst
grep -q 'systemd-sysusers.*pinhole.conf' "$post" && ok "postinst runs systemd-sysusers pinhole.conf" ||
    bad "postinst does not run systemd-sysusers"
grep -q 'daemon-reload' "$post" && ok "postinst reloads systemd" || bad "postinst has no daemon-reload"
grep -q 'deb-systemd-helper enable pinhole.service' "$post" && ok "postinst enables pinhole.service" ||
    bad "postinst does not enable pinhole.service"
# The user must exist before the service starts.
if [[ $(grep -n 'systemd-sysusers' "$post" | head -n 1 | cut -d: -f1) -lt $(grep -n 'deb-systemd-invoke' "$post" | head -n 1 | cut -d: -f1) ]]; then
    ok "postinst creates the user before it starts the service"
else
    bad "postinst starts the service before systemd-sysusers runs"
fi
# The packaged C library still has its symbols (a stripped libpinhole.a links nothing), and
# the packaged header is the committed one.
dpkg-deb --fsys-tarfile "$deb" | tar -xO ./usr/lib/libpinhole.a >"$tmp/libpinhole.a"
# Through files: `nm | grep -q` fails under pipefail when grep stops reading early.
nm "$tmp/libpinhole.a" >"$tmp/a.syms" 2>/dev/null || true
grep -q ' T pinhole_subscriber_open$' "$tmp/a.syms" &&
    ok "libpinhole.a defines pinhole_subscriber_open" || bad "libpinhole.a lacks pinhole_subscriber_open"
dpkg-deb --fsys-tarfile "$deb" | tar -xO ./usr/lib/libpinhole.so >"$tmp/libpinhole.so"
nm -D --defined-only "$tmp/libpinhole.so" >"$tmp/so.syms" 2>/dev/null || true
grep -q ' T pinhole_subscriber_next$' "$tmp/so.syms" &&
    ok "libpinhole.so exports pinhole_subscriber_next" || bad "libpinhole.so lacks pinhole_subscriber_next"
cmp -s <(dpkg-deb --fsys-tarfile "$deb" | tar -xO ./usr/include/pinhole.h) include/pinhole.h &&
    ok "usr/include/pinhole.h is include/pinhole.h" || bad "the packaged pinhole.h differs from include/pinhole.h"
# The packaged C and C++ examples build against the package alone, through its pinhole.pc.
if command -v cc >/dev/null && command -v c++ >/dev/null && command -v pkg-config >/dev/null; then
    dpkg-deb -x "$deb" "$tmp/root"
    pc() {
        PKG_CONFIG_SYSROOT_DIR="$tmp/root" PKG_CONFIG_LIBDIR="$tmp/root/usr/lib/pkgconfig" \
            PKG_CONFIG_ALLOW_SYSTEM_CFLAGS=1 PKG_CONFIG_ALLOW_SYSTEM_LIBS=1 pkg-config "$@" pinhole
    }
    doc=$tmp/root/usr/share/doc/pinhole/examples
    # shellcheck disable=SC2046 # pkg-config's flags are words
    cc -std=c11 "$doc/c/subscribe.c" $(pc --cflags --libs) -o "$tmp/subscribe-c" 2>"$tmp/cc.log" &&
        ok "examples/c/subscribe.c builds with \$(pkg-config --cflags --libs pinhole) ($(pc --modversion))" ||
        bad "examples/c/subscribe.c does not build against the package: $(head -3 "$tmp/cc.log")"
    # shellcheck disable=SC2046
    c++ -std=c++17 "$doc/cpp/subscribe.cpp" $(pc --cflags --libs) -o "$tmp/subscribe-cpp" 2>"$tmp/cxx.log" &&
        ok "examples/cpp/subscribe.cpp builds with pkg-config" ||
        bad "examples/cpp/subscribe.cpp does not build against the package: $(head -3 "$tmp/cxx.log")"
else
    echo "skip - cc, c++ or pkg-config missing: the packaged examples were not built"
fi
depends=$(dpkg-deb -f "$deb" Depends)
[[ $depends == *libc6* && $depends == *systemd* ]] &&
    ok "Depends: $depends" || bad "Depends lacks libc6 or systemd: $depends"
cmp -s <(dpkg-deb --fsys-tarfile "$deb" | tar -xO ./usr/lib/systemd/system/pinhole.service) packaging/pinhole.service &&
    ok "the unit is packaging/pinhole.service" || bad "the packaged unit differs from packaging/pinhole.service"
echo "package: $deb ($(du -h "$deb" | cut -f1), $(wc -l <"$tmp/files") entries)"

if [[ $failures != 0 ]]; then
    echo "build-deb: $failures check(s) failed" >&2
    exit 1
fi
printf '%s\n' "$deb" >&3
