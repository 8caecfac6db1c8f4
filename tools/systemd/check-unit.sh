#!/usr/bin/env bash
# Static checks of packaging/pinhole.service (or the unit file given) with the host's
# systemd-analyze: `verify` must print nothing, and `security --offline=yes` must rate the
# exposure 2.0 or lower. verify wants ExecStart's and ExecReload's binary to exist, so when
# /usr/bin/pinhole is not installed it checks a copy of the unit whose Exec*= lines name
# /bin/true instead (nothing else changes). Needs only systemd's tools, not systemd as PID 1.
#
# usage: check-unit.sh [UNIT]      (default: packaging/pinhole.service)
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
unit=${1:-$here/../../packaging/pinhole.service}
max=2.0
command -v systemd-analyze >/dev/null ||
    { echo "check-unit: systemd-analyze not found: apt-get install --no-install-recommends systemd" >&2 && exit 1; }
[[ -f $unit ]] || { echo "check-unit: no unit file $unit" >&2 && exit 1; }

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
copy=$tmp/$(basename "$unit")
if [[ -x /usr/bin/pinhole ]]; then
    cp "$unit" "$copy"
else
    sed 's#^\(Exec[A-Za-z]*\)=/usr/bin/pinhole #\1=/bin/true #' "$unit" >"$copy"
fi

failures=0
out=$(cd "$tmp" && systemd-analyze verify --man=no "$copy" 2>&1) || true
if [[ -z $out ]]; then
    echo "ok   - systemd-analyze verify: nothing to say"
else
    echo "FAIL - systemd-analyze verify:"
    printf '%s\n' "$out" | sed 's/^/    /'
    failures=$((failures + 1))
fi

report=$(cd "$tmp" && systemd-analyze security --offline=yes --no-pager "$copy" 2>&1) || true
level=$(printf '%s\n' "$report" | sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')
if [[ -z $level ]]; then
    echo "FAIL - systemd-analyze security printed no exposure level:"
    printf '%s\n' "$report" | tail -n 5 | sed 's/^/    /'
    failures=$((failures + 1))
elif awk -v l="$level" -v m="$max" 'BEGIN { exit !(l <= m) }'; then
    echo "ok   - systemd-analyze security: exposure $level (at most $max); what is left open:"
    printf '%s\n' "$report" | grep '^✗' | awk '{ printf "    %-45s %s\n", $2, $NF }'
else
    echo "FAIL - systemd-analyze security: exposure $level, more than $max:"
    printf '%s\n' "$report" | grep '^✗' | sed 's/^/    /'
    failures=$((failures + 1))
fi
exit $((failures > 0))
