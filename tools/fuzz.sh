#!/usr/bin/env bash
# Coverage-guided fuzzing of pinhole's parsers (fuzz/, cargo-fuzz on the nightly toolchain).
#
#   tools/fuzz.sh brief           CI: every target for a bounded time on the committed corpus
#                                 (fuzz/corpus/<target>); fails on any crash, panic, hang or
#                                 allocation over the limit. Installs cargo-fuzz if missing.
#   tools/fuzz.sh long [RUNS]     every target for RUNS executions (default 1000000), one at a
#                                 time, printing executions, coverage, corpus size, wall time.
#   tools/fuzz.sh run TARGET ARGS pass ARGS to `cargo fuzz run TARGET` (a corpus, -runs=...).
#
# Environment: FUZZ_SECONDS (brief mode's time per target, default 30), FUZZ_TARGETS (a subset,
# space separated). New inputs found go to fuzz/work/<target> (ignored by git), so the
# committed corpus only changes when someone minimises it with `cargo fuzz cmin`.
set -euo pipefail
cd "$(dirname "$0")/.."

TARGETS=${FUZZ_TARGETS:-"dng recording_toml config camera_info_yaml mipi_unpack mjpeg share_header"}
# A huge allocation from a size a header claims is a crash, not a slow run.
LIMITS=(-rss_limit_mb=2048 -malloc_limit_mb=1024 -timeout=10)
# Inputs of the few-kilobyte kind the parsers meet; the DNG reader gets more room.
max_len() { case $1 in dng) echo 65536 ;; mjpeg) echo 32768 ;; *) echo 8192 ;; esac; }

ensure_cargo_fuzz() {
    if ! rustup toolchain list | grep -q '^nightly'; then
        rustup toolchain install nightly --profile minimal
    fi
    if ! cargo fuzz --version >/dev/null 2>&1; then
        cargo install --locked cargo-fuzz
    fi
}

build() {
    # One build for all targets (address sanitizer: libFuzzer's malloc limit needs its hooks).
    nice -n 15 cargo +nightly fuzz build
}

# run TARGET SECONDS_OR_EMPTY RUNS_OR_EMPTY: prints the final libFuzzer stats line.
run() {
    local t=$1 secs=$2 runs=$3 log
    mkdir -p "fuzz/work/$t" "fuzz/corpus/$t"
    log=$(mktemp)
    local args=("${LIMITS[@]}" -max_len="$(max_len "$t")" -print_final_stats=1)
    [[ -n $secs ]] && args+=(-max_total_time="$secs")
    [[ -n $runs ]] && args+=(-runs="$runs")
    local start=$SECONDS status=0
    nice -n 15 cargo +nightly fuzz run "$t" "fuzz/work/$t" "fuzz/corpus/$t" -- "${args[@]}" \
        >"$log" 2>&1 || status=$?
    local wall=$((SECONDS - start))
    local execs cov ft corpus
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo "?")
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || echo "?")
    ft=$(grep -o 'ft: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || echo "?")
    corpus=$(grep -o 'corp: [0-9]*/[0-9]*[a-zA-Z]*' "$log" | tail -1 | cut -d' ' -f2 || echo "?")
    printf '%-18s execs %-9s cov %-6s ft %-7s corpus %-12s wall %4ss  %s\n' \
        "$t" "$execs" "$cov" "$ft" "$corpus" "$wall" \
        "$([[ $status == 0 ]] && echo ok || echo "CRASH (exit $status)")"
    if [[ $status != 0 ]]; then
        grep -E 'panicked at|ERROR: libFuzzer|SUMMARY|Test unit written|^thread' "$log" | head -20
        echo "full log: $log"
        return 1
    fi
    rm -f "$log"
}

mode=${1:-brief}
case $mode in
brief)
    ensure_cargo_fuzz
    build
    failed=0
    for t in $TARGETS; do
        run "$t" "${FUZZ_SECONDS:-30}" "" || failed=1
    done
    exit $failed
    ;;
long)
    ensure_cargo_fuzz
    build
    failed=0
    for t in $TARGETS; do
        run "$t" "" "${2:-1000000}" || failed=1
    done
    exit $failed
    ;;
run)
    shift
    ensure_cargo_fuzz
    t=$1
    shift
    # libFuzzer refuses a corpus directory that does not exist.
    mkdir -p "fuzz/work/$t" "fuzz/corpus/$t"
    nice -n 15 cargo +nightly fuzz run "$t" "$@"
    ;;
*)
    echo "usage: tools/fuzz.sh brief | long [RUNS] | run TARGET [ARGS]" >&2
    exit 2
    ;;
esac
