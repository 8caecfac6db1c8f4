#!/usr/bin/env bash
# Boot a throwaway qemu VM (TCG) with the vivid virtual camera loaded (or vimc, or both) and run
# one command in it.
#
# usage: run.sh [options] -- COMMAND [ARGS...]
#   --vivid "PARAMS"  vivid's module parameters (default: "n_devs=2 multiplanar=1,2 node_types=0x1,0x1")
#   --no-vivid        do not load vivid
#   --vimc ["PARAMS"] load vimc (built once from Debian's kernel source, see vimc.sh), with PARAMS
#                     when the next word does not start with "-"; vivid is then not loaded unless
#                     --vivid is given too
#   --mem M           guest memory, as qemu's -m takes it (default 1024M)
#   --smp N           guest CPUs (default 1)
#   --cpu MODEL       qemu CPU model (default Nehalem: SSE4.2 and POPCNT; "max" boots slower)
#   --timeout S       seconds before qemu is killed (default 300); exit status 124 then
#   --bin PATH        copy PATH into the guest as /usr/local/bin/$(basename PATH), with the
#                     libraries ldd names for it (and the loader) at their own absolute paths;
#                     may be given more than once (busybox's sh prefers its own applets: call a
#                     binary named like one, e.g. stat, as /usr/local/bin/stat)
#   --share DIR       host directory mounted read-write over 9p at the same path in the guest
#                     (default: the repository root); the command starts in the current directory
#                     when that is inside DIR, else in /
#   --no-share        mount nothing
#   --timings         print boot and run times on stderr at the end
#   --console         copy the guest's kernel console to stderr as it comes (for debugging)
#   --keep            keep the run's directory (console log, control files) and say where it is
#
# The words of COMMAND are joined with spaces and run by the guest's sh -c, as ssh does, as root,
# with no standard input. Its standard output and error come back on run.sh's own, as they are
# written (two virtio-serial ports), and run.sh exits with its exit status. run.sh's own
# failures exit 125 (setup, a guest that died without a status) or 124 (timeout).
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# shellcheck source=lib.sh
. "$here/lib.sh"

usage() {
    # The comment block at the top of this file.
    awk 'NR >= 2 && !/^#/ { exit } NR >= 2 { sub(/^# ?/, ""); print }' "$0" >&2
    exit 2
}

vivid="n_devs=2 multiplanar=1,2 node_types=0x1,0x1"
load_vivid=1 vivid_asked=0
vimc="" load_vimc=0
mem=1024M
smp=1
cpu=Nehalem
timeout_s=300
bins=()
share=$(cd "$here/../.." && pwd)
timings=0
console=0
keep=0
while [[ $# -gt 0 ]]; do
    case $1 in
        --vivid) vivid=${2?--vivid needs an argument} vivid_asked=1 && shift 2 ;;
        --no-vivid) load_vivid=0 vivid_asked=0 && shift ;;
        --vimc)
            load_vimc=1 && shift
            if [[ $# -gt 0 && $1 != -* ]]; then vimc=$1 && shift; fi
            ;;
        --mem) mem=${2?--mem needs an argument} && shift 2 ;;
        --smp) smp=${2?--smp needs an argument} && shift 2 ;;
        --cpu) cpu=${2?--cpu needs an argument} && shift 2 ;;
        --timeout) timeout_s=${2?--timeout needs an argument} && shift 2 ;;
        --bin) bins+=("${2?--bin needs an argument}") && shift 2 ;;
        --share) share=${2?--share needs an argument} && shift 2 ;;
        --no-share) share="" && shift ;;
        --timings) timings=1 && shift ;;
        --console) console=1 && shift ;;
        --keep) keep=1 && shift ;;
        --) shift && break ;;
        -h | --help) usage ;;
        *) printf 'run.sh: unknown option %s\n' "$1" >&2 && usage ;;
    esac
done
[[ $# -gt 0 ]] || usage
# --vimc replaces vivid unless vivid was asked for by name.
[[ $load_vimc == 0 || $vivid_asked == 1 ]] || load_vivid=0
[[ $vivid_asked == 0 ]] || load_vivid=1
[[ $timeout_s =~ ^[0-9]+$ ]] || vm_die "--timeout takes whole seconds, not '$timeout_s'"
[[ $smp =~ ^[0-9]+$ ]] || vm_die "--smp takes a number, not '$smp'"

vm_need qemu-system-x86_64 qemu-system-x86
vm_need timeout coreutils
if [[ $load_vimc == 1 ]]; then
    "$here/prepare.sh" -q --vimc
else
    "$here/prepare.sh" -q
fi
# shellcheck source=/dev/null
. "$PINHOLE_VM_CACHE/current.env"
[[ $load_vimc == 0 || -s ${VM_VIMC_CPIO:-} ]] || vm_die "prepare.sh --vimc left no vimc initramfs"

if [[ -n $share ]]; then
    [[ -d $share ]] || vm_die "--share $share: no such directory"
    share=$(cd "$share" && pwd -P)
    # The share is mounted over the guest's own tree: it must not hide what the guest runs on.
    case $share/ in
        /proc/* | /sys/* | /dev/* | /run/*) vm_die "--share $share: not under /proc, /sys, /dev or /run" ;;
    esac
    for p in /bin /sbin /lib /lib64 /usr/bin /usr/sbin /usr/lib /usr/lib64 /usr/local/bin /etc /tmp /root; do
        case $p/ in
            "$share"/*) vm_die "--share $share would hide the guest's $p" ;;
        esac
    done
fi
for b in "${bins[@]}"; do
    [[ -f $b && -x $b ]] || vm_die "--bin $b: not an executable file"
done

run=$(mktemp -d "${TMPDIR:-/tmp}/pinhole-vm.XXXXXX")
qpid="" tails=()
# shellcheck disable=SC2317 # called from the EXIT trap
cleanup() {
    local p
    if [[ -n $qpid ]] && kill -0 "$qpid" 2>/dev/null; then
        kill "$qpid" 2>/dev/null || true
        wait "$qpid" 2>/dev/null || true
    fi
    for p in "${tails[@]}"; do kill "$p" 2>/dev/null || true; done
    if [[ $keep == 1 ]]; then
        vm_log "kept $run"
    else
        rm -rf "$run"
    fi
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

ctl=$run/ctl
mkdir -p "$ctl"
printf '%s\n' "$*" >"$ctl/cmd"
printf '%s\n' "$share" >"$ctl/share"
cwd=/
if [[ -n $share ]]; then
    here_now=$(pwd -P)
    case $here_now/ in "$share"/*) cwd=$here_now ;; esac
fi
printf '%s\n' "$cwd" >"$ctl/cwd"
[[ $load_vivid == 0 ]] || printf '%s\n' "$vivid" >"$ctl/vivid"
[[ $load_vimc == 0 ]] || printf '%s\n' "$vimc" >"$ctl/vimc"

# The initramfs: the cached base, then with --vimc the vimc overlay (vimc.ko and a modules.dep
# that replaces the base's), then when there are --bin files an archive of them (the kernel
# unpacks concatenated archives in order, a later file replacing an earlier one).
parts=("$VM_BASE_CPIO")
[[ $load_vimc == 0 ]] || parts+=("$VM_VIMC_CPIO")
if [[ ${#bins[@]} -gt 0 ]]; then
    stage=$run/stage
    mkdir -p "$stage"
    for b in "${bins[@]}"; do
        vm_stage_binary "$b" "$stage" "/usr/local/bin/$(basename "$b")"
    done
    vm_cpio "$stage" "$run/extra.cpio"
    rm -rf "$stage"
    parts+=("$run/extra.cpio")
fi
initrd=$VM_BASE_CPIO
if [[ ${#parts[@]} -gt 1 ]]; then
    cat "${parts[@]}" >"$run/initrd.cpio"
    rm -f "$run/extra.cpio"
    initrd=$run/initrd.cpio
fi

# qemu takes a comma in an option value as ",,".
q() { printf '%s' "${1//,/,,}"; }
# shellcheck disable=SC2054 # the commas are qemu's
args=(
    -accel tcg -M pc -cpu "$cpu" -m "$mem" -smp "$smp"
    -nographic -nodefaults -no-reboot -monitor none
    -kernel "$VM_KERNEL" -initrd "$initrd"
    -append "console=ttyS0 quiet loglevel=3 panic=-1 mitigations=off tsc=reliable no_timer_check cryptomgr.notests"
    -serial "file:$(q "$run/console.log")"
    -virtfs "local,path=$(q "$ctl"),mount_tag=pinhole.ctl,security_model=none,id=ctl"
    -device virtio-serial-pci,id=vser
    -chardev "file,id=vout,path=$(q "$run/stdout")"
    -device virtserialport,bus=vser.0,chardev=vout,name=pinhole.stdout
    -chardev "file,id=verr,path=$(q "$run/stderr")"
    -device virtserialport,bus=vser.0,chardev=verr,name=pinhole.stderr
)
if [[ -n $share ]]; then
    args+=(-virtfs "local,path=$(q "$share"),mount_tag=pinhole.share,security_model=none,id=share")
fi

: >"$run/stdout"
: >"$run/stderr"
: >"$run/console.log"
t0=$(date +%s.%N)
timeout -k 5 "$timeout_s" qemu-system-x86_64 "${args[@]}" </dev/null >"$run/qemu.log" 2>&1 &
qpid=$!
# tail --pid reads the files once more after qemu is gone, so nothing written last is lost.
tail -c +1 -f --pid="$qpid" "$run/stdout" &
tails+=($!)
tail -c +1 -f --pid="$qpid" "$run/stderr" >&2 &
tails+=($!)
if [[ $console == 1 ]]; then
    tail -c +1 -f --pid="$qpid" "$run/console.log" | sed -u 's/^/[console] /' >&2 &
    tails+=($!)
fi
qrc=0
wait "$qpid" || qrc=$?
qpid=""
for p in "${tails[@]}"; do wait "$p" || true; done
tails=()
t1=$(date +%s.%N)

console_tail() {
    local where=""
    [[ $keep == 1 ]] && where=" ($run/console.log)"
    vm_log "last lines of the guest console$where:"
    # Without SeaBIOS's terminal escapes; the last line may lack its newline.
    { sed -e 's/\x1b\[[0-9;?]*[A-Za-z]//g' -e 's/\x1bc//g' "$run/console.log" && echo; } |
        grep -v '^$' | tail -n 30 | sed 's/^/    /' >&2 || true
    if [[ -s $run/qemu.log ]]; then
        vm_log "qemu said:"
        sed 's/^/    /' "$run/qemu.log" >&2
    fi
}

if [[ $timings == 1 ]]; then
    start=$(cat "$ctl/t_start" 2>/dev/null || echo "?")
    end=$(cat "$ctl/t_end" 2>/dev/null || echo "?")
    awk -v t0="$t0" -v t1="$t1" -v s="$start" -v e="$end" 'BEGIN {
        cmd = (s == "?" || e == "?") ? "?" : sprintf("%.2f", e - s)
        printf "pinhole-vm: timings: boot-to-command %s s (guest uptime), command %s s, total %.2f s (qemu wall clock)\n", s, cmd, t1 - t0
    }' >&2
fi

if [[ $qrc == 124 || $qrc == 137 ]]; then
    printf 'pinhole-vm: error: timed out after %s s: qemu killed\n' "$timeout_s" >&2
    console_tail
    exit 124
fi
if [[ -s $ctl/rc ]]; then
    rc=$(cat "$ctl/rc")
    [[ $rc =~ ^[0-9]+$ ]] || vm_die "the guest wrote a bad exit status '$rc'"
    exit "$rc"
fi
if [[ -s $ctl/setup_error ]]; then
    printf 'pinhole-vm: error: guest setup failed: %s\n' "$(cat "$ctl/setup_error")" >&2
else
    printf 'pinhole-vm: error: the guest stopped without an exit status (qemu exit %s)\n' "$qrc" >&2
fi
console_tail
exit 125
