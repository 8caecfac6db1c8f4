#!/usr/bin/env bash
# Fetch a Debian kernel and build what the vivid VM needs ahead of a run:
#   - the kernel's uncompressed vmlinux (boots through the PVH entry, about twice as fast);
#   - the modules vivid, 9p and virtio need, with their dependencies, and a modules.dep for them;
#   - a base initramfs: busybox-static, /init (init.sh), the modules, v4l2-ctl and media-ctl with
#     their libraries;
#   - with --vimc, also vimc.ko built from Debian's kernel source and an initramfs overlay holding
#     it and the modules it needs (vimc.sh; about a minute the first time).
# Everything lands in ${PINHOLE_VM_CACHE:-$HOME/.cache/pinhole-vm}; a second run finds it there and
# only checks it (well under a second). run.sh calls this itself.
#
# usage: prepare.sh [-q] [--vimc]     (-q: say nothing when all is cached)
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# shellcheck source=lib.sh
. "$here/lib.sh"

quiet=0 vimc=0
for a in "$@"; do
    case $a in
        -q) quiet=1 ;;
        --vimc) vimc=1 ;;
        *) vm_die "usage: prepare.sh [-q] [--vimc]" ;;
    esac
done
say() { [[ $quiet == 1 ]] || vm_log "$@"; }

# The modules the guest's /init loads; their dependencies are found in modules.dep.
wanted_modules=(virtio_pci virtio_console 9pnet_virtio 9p vivid)

vm_need apt-get apt
vm_need apt-cache apt
vm_need dpkg-deb dpkg
vm_need xz xz-utils
vm_need cpio cpio
vm_need depmod kmod
vm_need busybox busybox-static
vm_need v4l2-ctl v4l-utils
vm_need media-ctl v4l-utils
vm_need ldd libc-bin
vm_need flock util-linux
busybox_bin=$(command -v busybox)
if [[ -n $(vm_host_libs "$busybox_bin") ]]; then
    vm_die "$busybox_bin is dynamically linked: install 'busybox-static' (apt-get install --no-install-recommends busybox-static)"
fi

mkdir -p "$PINHOLE_VM_CACHE/debs" "$PINHOLE_VM_CACHE/kernel"
exec 9>"$PINHOLE_VM_CACHE/.lock"
flock 9

# --- the kernel package -------------------------------------------------------------------
# linux-image-amd64's "Depends: linux-image-6.1.0-58-amd64 (= 6.1.194-1)" names both the package
# and its version. apt-cache takes over a second here, so a look-up is reused for a day
# (PINHOLE_VM_REFRESH=1 forces a new one).
lookup="$PINHOLE_VM_CACHE/kernel-lookup"
pkg="" version=""
if [[ ${PINHOLE_VM_REFRESH:-0} != 1 && -n $(find "$lookup" -mmin -1440 2>/dev/null) ]]; then
    read -r pkg version <"$lookup" || true
fi
if [[ -z $pkg ]]; then
    read -r pkg version < <(apt-cache show --no-all-versions linux-image-amd64 2>/dev/null |
        sed -n 's/^Depends:.*\(linux-image-[0-9][^ ,]*\) (= \([^)]*\)).*/\1 \2/p' | head -n 1) || true
    if [[ -n $pkg ]]; then
        printf '%s %s\n' "$pkg" "$version" >"$lookup"
    else
        pkg=$PINHOLE_VM_KERNEL_FALLBACK
        say "apt-cache names no kernel for linux-image-amd64 (run 'apt-get update'?); using $pkg"
        version=$(apt-cache show --no-all-versions "$pkg" 2>/dev/null |
            awk '$1 == "Version:" { print $2; exit }') || true
    fi
fi

deb=""
if [[ -n $version ]]; then
    # apt-get download writes an epoch's colon as %3a.
    want="$PINHOLE_VM_CACHE/debs/${pkg}_${version//:/%3a}_amd64.deb"
    if [[ ! -s $want ]]; then
        say "downloading $pkg $version"
        (cd "$PINHOLE_VM_CACHE/debs" && apt-get download -q -o APT::Sandbox::User=root "$pkg" >&2) ||
            vm_die "apt-get download $pkg failed"
    fi
    [[ -s $want ]] && deb=$want
fi
if [[ -z $deb ]]; then
    # apt cannot tell the version (no lists, offline): use the newest one already cached.
    deb=$(find "$PINHOLE_VM_CACHE/debs" -name "${pkg}_*_amd64.deb" | LC_ALL=C sort -V | tail -n 1)
    [[ -n $deb ]] || vm_die "no $pkg .deb in $PINHOLE_VM_CACHE/debs and apt-get could not fetch one"
fi
kname=$(basename "$deb" .deb)
kdir="$PINHOLE_VM_CACHE/kernel/$kname"

# extract_vmlinux VMLINUZ OUT: the ELF kernel inside a bzImage whose payload is xz.
extract_vmlinux() {
    local img=$1 out=$2 off magic
    # The xz stream magic is FD 37 7A 58 5A 00; grep cannot take the NUL, the first five suffice
    # since the result must be an ELF file anyway.
    while IFS=: read -r off _; do
        tail -c +$((off + 1)) "$img" | xz -dcq >"$out.tmp" 2>/dev/null || true # trailing data
        magic=$(head -c 4 "$out.tmp" | od -An -tx1 | tr -d ' \n')
        if [[ $magic == 7f454c46 ]]; then
            mv "$out.tmp" "$out"
            return 0
        fi
    done < <(LC_ALL=C grep -obUaF $'\xfd7zXZ' "$img")
    rm -f "$out.tmp"
    return 1
}

if [[ ! -e $kdir/.done ]]; then
    say "unpacking $kname"
    rm -rf "$kdir"
    mkdir -p "$kdir"
    tree="$kdir/deb"
    dpkg-deb -x "$deb" "$tree"
    vmlinuz=$(find "$tree/boot" -name 'vmlinuz-*' | head -n 1)
    [[ -n $vmlinuz ]] || vm_die "$deb has no boot/vmlinuz-*"
    kver=${vmlinuz##*/vmlinuz-}
    if extract_vmlinux "$vmlinuz" "$kdir/vmlinux"; then
        kernel_image=vmlinux
    else
        say "no xz-compressed ELF found in $vmlinuz: booting the bzImage (slower)"
        cp "$vmlinuz" "$kdir/vmlinuz"
        kernel_image=vmlinuz
    fi

    # Modules live in lib/modules or (merged /usr) usr/lib/modules; depmod -b wants lib/modules.
    if [[ ! -d $tree/lib/modules/$kver && -d $tree/usr/lib/modules/$kver ]]; then
        mkdir -p "$tree/lib/modules"
        ln -s "../../usr/lib/modules/$kver" "$tree/lib/modules/$kver"
    fi
    mdir="$tree/lib/modules/$kver"
    [[ -d $mdir ]] || vm_die "$deb has no modules for $kver"
    depmod -b "$tree" "$kver"

    # The closure of wanted_modules: modules.dep already lists each module's dependencies
    # transitively, so one look-up per wanted module is enough.
    declare -A need=()
    for m in "${wanted_modules[@]}"; do
        line=$(grep -E "(^|/)${m}\.ko(\.xz|\.zst|\.gz)?:" "$mdir/modules.dep" || true)
        if [[ -z $line ]]; then
            if grep -qE "(^|/)${m}\.ko$" "$mdir/modules.builtin"; then
                continue # built into the kernel
            fi
            vm_die "module $m is neither in $kver's modules.dep nor built in"
        fi
        for f in ${line/:/}; do need[$f]=1; done
    done

    root="$kdir/modroot"
    for f in "${!need[@]}"; do
        mkdir -p "$root/lib/modules/$kver/$(dirname "$f")"
        case $f in
            *.ko.xz) xz -dc "$mdir/$f" >"$root/lib/modules/$kver/${f%.xz}" ;;
            *.ko.zst)
                vm_need zstd zstd
                zstd -qdc "$mdir/$f" >"$root/lib/modules/$kver/${f%.zst}"
                ;;
            *.ko.gz) gzip -dc "$mdir/$f" >"$root/lib/modules/$kver/${f%.gz}" ;;
            *) cp "$mdir/$f" "$root/lib/modules/$kver/$f" ;;
        esac
    done
    for f in modules.builtin modules.builtin.modinfo modules.order; do
        [[ -e $mdir/$f ]] && cp "$mdir/$f" "$root/lib/modules/$kver/"
    done
    depmod -b "$root" "$kver"
    rm -rf "$tree"
    printf 'VM_KVER=%s\nVM_KERNEL=%s\nVM_MODULES=%s\n' \
        "$kver" "$kdir/$kernel_image" "${#need[@]}" >"$kdir/kernel.env"
    touch "$kdir/.done"
fi
# shellcheck source=/dev/null
. "$kdir/kernel.env"

# --- the base initramfs -------------------------------------------------------------------
# Keyed by everything that goes into it, so a changed init.sh or a new busybox rebuilds it.
v4l2_ctl=$(command -v v4l2-ctl)
media_ctl=$(command -v media-ctl)
key=$(
    {
        printf '%s\n' "$kname"
        cat "$here/init.sh" "$here/prepare.sh" "$here/lib.sh"
        sha256sum "$busybox_bin" "$v4l2_ctl" "$media_ctl"
        { vm_host_libs "$v4l2_ctl" && vm_host_libs "$media_ctl"; } | sort -u | while IFS= read -r l; do sha256sum "$l"; done
    } | sha256sum | cut -c1-16
)
base="$PINHOLE_VM_CACHE/base-$key.cpio"
if [[ ! -s $base ]]; then
    say "building the base initramfs"
    stage=$(mktemp -d "$PINHOLE_VM_CACHE/stage.XXXXXX")
    trap 'rm -rf "$stage"' EXIT
    mkdir -p "$stage"/{bin,sbin,usr/bin,usr/sbin,usr/local/bin,etc,proc,sys,dev,tmp,run,root,lib,mnt}
    cp "$busybox_bin" "$stage/bin/busybox"
    # Every applet as a link, where Debian's busybox would install it ("usr/bin/awk", ...).
    while IFS= read -r applet; do
        [[ -e $stage/$applet || -L $stage/$applet ]] || ln -s /bin/busybox "$stage/$applet"
    done < <("$stage/bin/busybox" --list-full)
    [[ -e $stage/bin/sh ]] || ln -s busybox "$stage/bin/sh"
    cp -a "$kdir/modroot/lib/modules" "$stage/lib/"
    vm_stage_binary "$v4l2_ctl" "$stage" /usr/bin/v4l2-ctl
    vm_stage_binary "$media_ctl" "$stage" /usr/bin/media-ctl
    install -m 0755 "$here/init.sh" "$stage/init"
    printf 'root:x:0:0:root:/root:/bin/sh\n' >"$stage/etc/passwd"
    printf 'root:x:0:\nvideo:x:44:\n' >"$stage/etc/group"
    vm_cpio "$stage" "$base.tmp"
    mv "$base.tmp" "$base"
    find "$PINHOLE_VM_CACHE" -maxdepth 1 -name 'base-*.cpio' ! -name "base-$key.cpio" -delete
fi

# --- vimc (only when asked: it downloads 155 MB and builds for about a minute, once) -------
vimc_cpio=""
if [[ $vimc == 1 ]]; then
    PINHOLE_VM_LOCKED=1 PINHOLE_VM_QUIET=$quiet "$here/vimc.sh" "$deb" "$VM_KVER" "$kdir/modroot"
    # shellcheck source=/dev/null
    . "$PINHOLE_VM_CACHE/vimc/$kname/vimc.env"
    vimc_cpio=$VM_VIMC_CPIO
fi

{
    printf 'VM_KERNEL_DEB=%s\n' "$kname"
    printf 'VM_KVER=%s\nVM_KERNEL=%s\nVM_BASE_CPIO=%s\n' "$VM_KVER" "$VM_KERNEL" "$base"
    printf 'VM_VIMC_CPIO=%s\n' "$vimc_cpio"
} >"$PINHOLE_VM_CACHE/current.env.tmp"
mv "$PINHOLE_VM_CACHE/current.env.tmp" "$PINHOLE_VM_CACHE/current.env"
say "ready: $kname ($VM_KVER, $VM_MODULES modules), $(basename "$VM_KERNEL"), $(basename "$base")"
