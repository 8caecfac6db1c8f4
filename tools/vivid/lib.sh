# shellcheck shell=bash disable=SC2034
# Helpers shared by prepare.sh, run.sh and selftest.sh (sourced, not run).

PINHOLE_VM_CACHE=${PINHOLE_VM_CACHE:-${HOME:-/root}/.cache/pinhole-vm}
# The kernel package used when apt-cache cannot tell what linux-image-amd64 depends on.
PINHOLE_VM_KERNEL_FALLBACK=linux-image-6.1.0-58-amd64

vm_log() { printf 'pinhole-vm: %s\n' "$*" >&2; }
# Exit status 125 for the harness's own failures, as the guest command may use any other.
vm_die() {
    printf 'pinhole-vm: error: %s\n' "$*" >&2
    exit 125
}

# vm_need TOOL PACKAGE: fail, naming the Debian package, when TOOL is not on PATH.
vm_need() {
    command -v "$1" >/dev/null 2>&1 ||
        vm_die "'$1' not found: install it with 'apt-get install --no-install-recommends $2'"
}

# vm_host_libs FILE: the shared libraries (and the loader) that FILE needs, one absolute path
# a line, as ldd names them; nothing for a static binary.
vm_host_libs() {
    local out
    if ! out=$(LC_ALL=C ldd "$1" 2>/dev/null); then
        return 0 # "not a dynamic executable"
    fi
    # "libc.so.6 => /lib/x86_64-linux-gnu/libc.so.6 (0x...)" and "/lib64/ld-linux-x86-64.so.2 (0x...)"
    printf '%s\n' "$out" | awk '
        $2 == "=>" && $3 ~ /^\// { print $3; next }
        $1 ~ /^\// { print $1 }'
}

# vm_stage_file SRC ROOT [DEST]: copy SRC (symlinks followed) to ROOT/DEST (default: SRC's own
# absolute path).
vm_stage_file() {
    local src=$1 root=$2 dest=${3:-$1}
    mkdir -p "$root$(dirname "$dest")"
    cp -L "$src" "$root$dest"
}

# vm_stage_binary SRC ROOT [DEST]: vm_stage_file plus every library ldd names for SRC, at the
# libraries' own absolute paths.
vm_stage_binary() {
    local src=$1 root=$2 dest=${3:-$1} lib
    vm_stage_file "$src" "$root" "$dest"
    while IFS= read -r lib; do
        [[ -n $lib ]] || continue
        [[ -e $root$lib ]] || vm_stage_file "$lib" "$root"
    done < <(vm_host_libs "$src")
}

# vm_cpio ROOT OUT: an uncompressed newc archive of ROOT, every file owned by root.
vm_cpio() {
    (cd "$1" && find . -mindepth 1 | LC_ALL=C sort | cpio --quiet -o -H newc -R 0:0) >"$2"
}
