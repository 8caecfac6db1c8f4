#!/usr/bin/env bash
# Build the kernel's vimc driver (Debian does not ship vimc.ko) for the kernel the VM boots, and
# an initramfs overlay that adds it, the stock modules it needs and a modules.dep for all of them.
#
#   - downloads (apt-get download) linux-headers-<kver> and the packages it depends on, at the
#     kernel package's own version, and linux-source-<major.minor> (the same version when the
#     archive has it, else the closest one: see pick_version);
#   - takes only drivers/media/test-drivers/vimc out of the source tarball;
#   - builds vimc.ko out of tree against the unpacked headers (make M=... CONFIG_VIDEO_VIMC=m);
#   - finds the modules vimc.ko depends on in the kernel package's modules.dep, and stages them
#     with vimc.ko (as extra/vimc.ko) over the base initramfs's modules.
# Everything lands in $PINHOLE_VM_CACHE/vimc/<kernel deb>/ and a second run only checks it.
#
# Run by prepare.sh (prepare.sh --vimc, or run.sh --vimc), which holds the cache's lock:
#   vimc.sh KERNEL_DEB KVER MODROOT
# writes $PINHOLE_VM_CACHE/vimc/<kernel deb>/vimc.env (VM_VIMC_CPIO=..., and what was built from
# what).
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# shellcheck source=lib.sh
. "$here/lib.sh"

if [[ ${PINHOLE_VM_LOCKED:-0} != 1 ]]; then
    # Alone, this would race prepare.sh for the cache: let prepare.sh run it.
    exec "$here/prepare.sh" --vimc
fi
[[ $# == 3 ]] || vm_die "usage: vimc.sh KERNEL_DEB KVER MODROOT (prepare.sh runs it)"
kdeb=$1 kver=$2 base_modroot=$3
quiet=${PINHOLE_VM_QUIET:-0}
say() { [[ $quiet == 1 ]] || vm_log "$@"; }

kname=$(basename "$kdeb" .deb)
vdir=$PINHOLE_VM_CACHE/vimc/$kname
debs=$PINHOLE_VM_CACHE/debs
[[ -e $vdir/.done ]] && exit 0

vm_need make make
vm_need gcc-12 gcc-12
vm_need tar tar
vm_need modinfo kmod
vm_need strip binutils

kversion=$(dpkg-deb -f "$kdeb" Version)
series=${kver%%-*}        # 6.1.0-59-amd64 -> 6.1.0
series=${series%.*}       # -> 6.1
say "building vimc for $kver ($kversion); this takes about a minute, once"
t_start=$(date +%s.%N)

# fetch PKG VERSION: the path of PKG's .deb at VERSION in the cache, downloaded if it is not there.
fetch() {
    local pkg=$1 ver=$2 f
    f=$(find "$debs" -maxdepth 1 -name "${pkg}_${ver//:/%3a}_*.deb" | head -n 1)
    if [[ -z $f ]]; then
        say "downloading $pkg $ver"
        (cd "$debs" && apt-get download -q -o APT::Sandbox::User=root "$pkg=$ver" >&2) ||
            vm_die "apt-get download $pkg=$ver failed (run 'apt-get update'?)"
        f=$(find "$debs" -maxdepth 1 -name "${pkg}_${ver//:/%3a}_*.deb" | head -n 1)
    fi
    [[ -n $f ]] || vm_die "apt-get download $pkg=$ver wrote no .deb"
    printf '%s\n' "$f"
}

# versions PKG: every version of PKG apt knows, one a line.
versions() { apt-cache madison "$1" 2>/dev/null | awk -F' *[|] *' '{ print $2 }' | sort -u; }

# pick_version PKG WANT: WANT if apt has it; else the newest version older than WANT; else the
# oldest one newer. Empty when apt knows none.
pick_version() {
    local pkg=$1 want=$2 v older="" newer=""
    while IFS= read -r v; do
        [[ -n $v ]] || continue
        if [[ $v == "$want" ]]; then
            printf '%s\n' "$v"
            return 0
        elif dpkg --compare-versions "$v" lt "$want"; then
            if [[ -z $older ]] || dpkg --compare-versions "$v" gt "$older"; then older=$v; fi
        elif [[ -z $newer ]] || dpkg --compare-versions "$v" lt "$newer"; then
            newer=$v
        fi
    done < <(versions "$pkg")
    printf '%s\n' "${older:-$newer}"
}

# cached_version PKG: the newest version of PKG already in the cache (offline fallback).
cached_version() {
    find "$debs" -maxdepth 1 -name "${1}_*.deb" -printf '%f\n' |
        sed "s/^${1}_\([^_]*\)_.*/\1/; s/%3a/:/" | sort -V | tail -n 1
}

rm -rf "$vdir"
mkdir -p "$vdir"
work=$(mktemp -d "$vdir/work.XXXXXX")
spid=""
# shellcheck disable=SC2317 # called from the EXIT trap
cleanup() {
    [[ -z $spid ]] || kill "$spid" 2>/dev/null || true
    rm -rf "$work"
}
trap cleanup EXIT

# --- the source: only the vimc directory, unpacked in the background ----------------------
src_pkg=linux-source-$series
src_ver=$(pick_version "$src_pkg" "$kversion")
[[ -n $src_ver ]] || src_ver=$(cached_version "$src_pkg")
[[ -n $src_ver ]] || vm_die "apt knows no $src_pkg and none is cached (run 'apt-get update'?)"
if [[ $src_ver != "$kversion" ]]; then
    vm_log "warning: no $src_pkg $kversion; building vimc from $src_pkg $src_ver, the closest"
fi
src_deb=$(fetch "$src_pkg" "$src_ver")
# The .deb holds usr/src/linux-source-6.1.tar.xz, whose top directory is linux-source-6.1/.
tarball=$(dpkg-deb -c "$src_deb" | awk '$NF ~ /\/usr\/src\/linux-source-.*\.tar\.xz$/ { print $NF; exit }')
[[ -n $tarball ]] || vm_die "$src_deb holds no usr/src/linux-source-*.tar.xz"
mkdir -p "$work/src"
(
    dpkg-deb --fsys-tarfile "$src_deb" | tar -xO "$tarball" | xz -dc |
        tar -x -C "$work/src" --wildcards '*/drivers/media/test-drivers/vimc/*'
) 2>"$work/src.log" &
spid=$!

# --- the headers, at exactly the kernel's version -----------------------------------------
hdr_pkg=linux-headers-$kver
hdebs=("$(fetch "$hdr_pkg" "$kversion")")
# "Depends: linux-headers-6.1.0-59-common (= 6.1.195-1), linux-kbuild-6.1 (>= 6.1.195-1),
# linux-compiler-gcc-12-x86": the first two are the rest of the tree (the compiler is gcc-12).
while read -r dep op ver; do
    case $dep in
        linux-headers-* | linux-kbuild-*) ;;
        *) continue ;;
    esac
    if [[ $op == ">=" ]]; then
        # The same version if there is one, else the newest that satisfies it.
        v=$(versions "$dep" | grep -Fx "$ver" || true)
        if [[ -z $v ]]; then
            v=$(versions "$dep" | sort -V | tail -n 1)
            [[ -n $v ]] && dpkg --compare-versions "$v" ge "$ver" || v=""
        fi
        [[ -n $v ]] || v=$(cached_version "$dep")
        ver=$v
    fi
    [[ -n $ver ]] || vm_die "no version of $dep for $hdr_pkg"
    hdebs+=("$(fetch "$dep" "$ver")")
done < <(dpkg-deb -f "${hdebs[0]}" Depends | tr ',' '\n' |
    sed -n 's/^ *\([^ ]*\) *(\([<>=]*\) *\([^)]*\)).*/\1 \2 \3/p')
[[ ${#hdebs[@]} -ge 3 ]] || vm_die "$hdr_pkg's Depends names no linux-headers-*-common and linux-kbuild-*"
hroot=$work/headers
for d in "${hdebs[@]}"; do dpkg-deb -x "$d" "$hroot"; done
htree=$hroot/usr/src/linux-headers-$kver
[[ -f $htree/Makefile && -f $htree/.config ]] || vm_die "$hdr_pkg has no usr/src/linux-headers-$kver/{Makefile,.config}"
# Its Makefile is one line, "include /usr/src/linux-headers-6.1.0-59-common/Makefile": point it
# at the copy unpacked here (the kernel's Makefile finds its source tree from its own path, and
# the scripts/ and tools/ links are relative).
sed -i "s|^include /usr/src/|include $hroot/usr/src/|" "$htree/Makefile"
inc=$(sed -n 's/^include //p' "$htree/Makefile" | head -n 1)
[[ -f $inc ]] || vm_die "the headers' Makefile includes $inc, which is not there"

# --- the kernel's module tree, for the modules vimc depends on ----------------------------
ktree=$work/kernel
dpkg-deb -x "$kdeb" "$ktree"
if [[ ! -d $ktree/lib/modules/$kver && -d $ktree/usr/lib/modules/$kver ]]; then
    mkdir -p "$ktree/lib/modules"
    ln -s "../../usr/lib/modules/$kver" "$ktree/lib/modules/$kver"
fi
kmods=$ktree/lib/modules/$kver
depmod -b "$ktree" "$kver"

wait "$spid" || vm_die "unpacking vimc from $src_deb failed: $(cat "$work/src.log")"
spid=""
srcdir=$(find "$work/src" -type d -path '*/drivers/media/test-drivers/vimc' | head -n 1)
[[ -n $srcdir && -f $srcdir/Makefile ]] || vm_die "$tarball has no drivers/media/test-drivers/vimc"
t_unpacked=$(date +%s.%N)

# --- the build ----------------------------------------------------------------------------
mkdir -p "$vdir/src"
cp -a "$srcdir/." "$vdir/src/"
build=$work/build
cp -a "$srcdir" "$build"
if ! make -C "$htree" M="$build" CONFIG_VIDEO_VIMC=m -j"$(nproc)" modules >"$vdir/build.log" 2>&1; then
    tail -n 30 "$vdir/build.log" >&2
    vm_die "building vimc.ko failed (log: $vdir/build.log)"
fi
t_built=$(date +%s.%N)
ko=$build/vimc.ko
magic=$(modinfo -F vermagic "$ko")
[[ $magic == "$kver "* ]] || vm_die "vimc.ko's vermagic '$magic' is not for $kver"
# Without its debug info (as Debian ships its modules): 2.6 MB less to unpack at each boot.
strip --strip-debug "$ko"
cp "$ko" "$vdir/vimc.ko"

# --- the overlay: vimc.ko, its dependencies, and a modules.dep for base + vimc ------------
# modules.dep lists each module's dependencies transitively, so a look-up per direct
# dependency of vimc.ko is enough.
declare -A need=()
IFS=, read -r -a deps <<<"$(modinfo -F depends "$ko")"
for m in "${deps[@]}"; do
    [[ -n $m ]] || continue
    # modinfo names them with dashes, files may use dashes or underscores.
    pat=$(printf '%s' "$m" | sed 's/[-_]/[-_]/g')
    line=$(grep -E "(^|/)${pat}\.ko(\.xz|\.zst|\.gz)?:" "$kmods/modules.dep" || true)
    if [[ -z $line ]]; then
        grep -qE "(^|/)${pat}\.ko$" "$kmods/modules.builtin" && continue
        vm_die "vimc depends on $m, which $kver neither ships nor builds in"
    fi
    for f in ${line/:/}; do need[$f]=1; done
done

root=$work/root
mkdir -p "$root/lib/modules"
cp -a "$base_modroot/lib/modules/$kver" "$root/lib/modules/"
mdst=$root/lib/modules/$kver
overlay=$vdir/overlay
mkdir -p "$overlay/lib/modules/$kver/extra"
mkdir -p "$mdst/extra"
cp "$ko" "$mdst/extra/vimc.ko"
cp "$ko" "$overlay/lib/modules/$kver/extra/vimc.ko"
names=(vimc)
for f in "${!need[@]}"; do
    plain=${f%.xz}
    plain=${plain%.zst}
    plain=${plain%.gz}
    names+=("$(basename "$plain" .ko)")
    [[ -e $mdst/$plain ]] && continue # already in the base initramfs
    mkdir -p "$mdst/$(dirname "$plain")" "$overlay/lib/modules/$kver/$(dirname "$plain")"
    case $f in
        *.ko.xz) xz -dc "$kmods/$f" >"$mdst/$plain" ;;
        *.ko.zst)
            vm_need zstd zstd
            zstd -qdc "$kmods/$f" >"$mdst/$plain"
            ;;
        *.ko.gz) gzip -dc "$kmods/$f" >"$mdst/$plain" ;;
        *) cp "$kmods/$f" "$mdst/$plain" ;;
    esac
    cp "$mdst/$plain" "$overlay/lib/modules/$kver/$plain"
done
depmod -b "$root" "$kver"
# The indexes depmod wrote replace the base's (a later cpio's file wins over an earlier one's).
for f in "$mdst"/modules.*; do cp "$f" "$overlay/lib/modules/$kver/"; done
grep -q '^extra/vimc.ko:' "$mdst/modules.dep" || vm_die "depmod did not list extra/vimc.ko"
vm_cpio "$overlay" "$vdir/vimc.cpio"

sorted=$(printf '%s\n' "${names[@]}" | LC_ALL=C sort | tr '\n' ' ')
{
    printf 'VM_VIMC_CPIO=%s\n' "$vdir/vimc.cpio"
    printf 'VM_VIMC_KERNEL=%q\n' "$kver $kversion"
    printf 'VM_VIMC_SOURCE=%q\n' "$src_pkg $src_ver"
    printf 'VM_VIMC_HEADERS=%q\n' "$(for d in "${hdebs[@]}"; do basename "$d" .deb; done | paste -sd' ')"
    printf 'VM_VIMC_MODULES=%q\n' "${sorted% }"
    awk -v a="$t_start" -v b="$t_unpacked" -v c="$t_built" -v d="$(date +%s.%N)" \
        'BEGIN { printf "VM_VIMC_SECONDS=\"unpack %.1f build %.1f stage %.1f\"\n", b - a, c - b, d - c }'
} >"$vdir/vimc.env"
touch "$vdir/.done"
# shellcheck source=/dev/null
. "$vdir/vimc.env"
say "vimc built from $src_pkg $src_ver (seconds: $VM_VIMC_SECONDS), modules: $VM_VIMC_MODULES"
