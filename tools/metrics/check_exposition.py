#!/usr/bin/env python3
"""Check a pinhole metrics scrape with the Prometheus project's own parser.

Reads an exposition from stdin (Prometheus text 0.0.4, or OpenMetrics with --openmetrics),
parses it with the `prometheus_client` package's parser and checks that every pinhole metric
family is there with its type, that each camera named with --cameras has its series in every
per-camera family, and that each histogram's buckets are cumulative, end in +Inf and agree
with _count.

Exit status: 0 good, 1 the exposition is wrong (each problem on its own line), 77 the parser is
not installed (`pip install prometheus-client`), unless --require makes that a failure too.

    curl -s http://127.0.0.1:9464/metrics | tools/metrics/check_exposition.py --cameras front
"""

import argparse
import math
import sys

SKIP = 77

# Family name as the parser reports it (counters without _total) -> type, per format.
FAMILIES = {
    "pinhole_frames_captured": "counter",
    "pinhole_frames_published": "counter",
    "pinhole_frames_dropped": "counter",
    "pinhole_driver_dropped_frames": "counter",
    "pinhole_stage_duration_seconds": "histogram",
    "pinhole_capture_to_publish_seconds": "histogram",
    "pinhole_subscribers": "gauge",
    "pinhole_reconnects": "counter",
    "pinhole_stream_restarts": "counter",
    "pinhole_camera_up": "gauge",
    "pinhole_camera_state": "gauge",
}
# Prometheus text has no info type: the build info is a gauge named pinhole_build_info there.
BUILD_INFO = {"text": ("pinhole_build_info", "gauge"), "openmetrics": ("pinhole_build", "info")}
# Label values every camera has a series for, per family with a second label.
PER_CAMERA = {
    "pinhole_frames_dropped": ("reason", {"pipeline", "bad", "failed"}),
    "pinhole_stage_duration_seconds": (
        "stage",
        {"source", "develop", "denoise", "undistort", "publish"},
    ),
    "pinhole_camera_state": (
        "state",
        {"starting", "streaming", "waiting", "failed", "stalled", "stopped"},
    ),
}


def check_histogram(family, problems):
    series = {}
    for s in family.samples:
        labels = {k: v for k, v in s.labels.items() if k != "le"}
        key = tuple(sorted(labels.items()))
        entry = series.setdefault(key, {"buckets": [], "count": None, "sum": None})
        if s.name.endswith("_bucket"):
            entry["buckets"].append((float(s.labels["le"]), s.value))
        elif s.name.endswith("_count"):
            entry["count"] = s.value
        elif s.name.endswith("_sum"):
            entry["sum"] = s.value
    for key, e in series.items():
        where = f"{family.name}{dict(key)}"
        buckets = sorted(e["buckets"])
        if not buckets or not math.isinf(buckets[-1][0]):
            problems.append(f"{where}: no le=\"+Inf\" bucket")
            continue
        counts = [c for _, c in buckets]
        if any(b < a for a, b in zip(counts, counts[1:])):
            problems.append(f"{where}: bucket counts are not cumulative: {counts}")
        if e["count"] is None or e["count"] != counts[-1]:
            problems.append(f"{where}: _count {e['count']} differs from the +Inf bucket {counts[-1]}")
        if e["sum"] is None or e["sum"] < 0 or (e["count"] == 0 and e["sum"] != 0):
            problems.append(f"{where}: _sum {e['sum']} is wrong for _count {e['count']}")


def check(text, openmetrics, cameras):
    if openmetrics:
        from prometheus_client.openmetrics.parser import text_string_to_metric_families
    else:
        from prometheus_client.parser import text_string_to_metric_families
    problems = []
    try:
        families = {f.name: f for f in text_string_to_metric_families(text)}
    except Exception as e:  # the parsers raise ValueError and friends
        return [f"the Prometheus parser refuses the exposition: {type(e).__name__}: {e}"]

    wanted = dict(FAMILIES)
    name, typ = BUILD_INFO["openmetrics" if openmetrics else "text"]
    wanted[name] = typ
    for name, typ in wanted.items():
        family = families.get(name)
        if family is None:
            problems.append(f"missing family {name} ({typ})")
        elif family.type != typ:
            problems.append(f"{name} is a {family.type}, want {typ}")
    build = families.get(name)
    if build is not None and not any("version" in s.labels for s in build.samples):
        problems.append(f"{name} has no version label")

    for family in families.values():
        if family.type == "histogram":
            check_histogram(family, problems)

    for camera in cameras:
        for name in FAMILIES:
            family = families.get(name)
            if family is None:
                continue
            labels = [s.labels for s in family.samples if s.labels.get("camera") == camera]
            if not labels:
                problems.append(f"{name} has no series for camera {camera!r}")
                continue
            if name in PER_CAMERA:
                key, values = PER_CAMERA[name]
                seen = {l.get(key) for l in labels}
                if not values <= seen:
                    problems.append(
                        f"{name} for camera {camera!r} lacks {key} {sorted(values - seen)}"
                    )
    return problems


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--openmetrics", action="store_true", help="the input is OpenMetrics text")
    ap.add_argument("--cameras", default="", help="comma-separated cameras that must be there")
    ap.add_argument(
        "--require",
        action="store_true",
        help="fail (exit 1) instead of skipping (77) when prometheus_client is missing",
    )
    args = ap.parse_args()
    try:
        import prometheus_client  # noqa: F401
    except ImportError:
        print(
            "check_exposition: the Python package prometheus_client is missing; "
            "install it with `pip install prometheus-client`",
            file=sys.stderr,
        )
        return 1 if args.require else SKIP
    text = sys.stdin.read()
    cameras = [c for c in args.cameras.split(",") if c]
    problems = check(text, args.openmetrics, cameras)
    for p in problems:
        print(f"check_exposition: {p}", file=sys.stderr)
    if problems:
        return 1
    kind = "OpenMetrics" if args.openmetrics else "Prometheus text 0.0.4"
    print(f"check_exposition: ok ({kind}, cameras: {', '.join(cameras) or 'none required'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
