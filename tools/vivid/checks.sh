# What the VM test scripts (test.sh, vimc-test.sh) share: the check counters and the build of a
# `--features full` test binary. Sourced, not run.

failures=0
ok() { printf 'ok   - %s\n' "$*"; }
bad() {
    printf 'FAIL - %s\n' "$*"
    failures=$((failures + 1))
}

# test_binary NAME: builds tests/NAME.rs with --features full and prints its executable's path.
test_binary() {
    local name=$1 bin
    cargo test --features full --test "$name" --no-run --message-format=json >"target/$name-build.json"
    bin=$(sed -n "s/.*\"executable\":\"\\([^\"]*$name-[0-9a-f]*\\)\".*/\\1/p" "target/$name-build.json" | tail -n 1)
    [[ -x $bin ]] || { echo "no $name test binary built" >&2; return 1; }
    printf '%s\n' "$bin"
}

# finish WHAT: says how the checks went and exits 1 if any failed.
finish() {
    if [[ $failures == 0 ]]; then
        echo "$1: all checks passed"
    else
        echo "$1: $failures check(s) failed"
        exit 1
    fi
}
