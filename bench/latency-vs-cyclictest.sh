#!/bin/bash
# The control thread's wake-up latency against cyclictest's, under the same conditions one
# after the other: cyclictest (rt-tests) with one SCHED_FIFO thread at the period, priority
# and duration given, memory locked; then `scarad latency` with the same three. Prints both
# summaries in µs, cyclictest's percentiles computed from its histogram (-h) exactly as scarad
# computes its own (1 µs bins; the percentile is the upper edge of the bin that holds it,
# capped by the maximum), and the ratios scarad / cyclictest of p99 and max.
#
#   bench/latency-vs-cyclictest.sh [--period-us 1000] [--priority 80] [--duration-s 30]
#
# SCARAD names the scarad binary (default: target/release/scarad, built when missing). As
# root it installs rt-tests when cyclictest is missing. Without root neither program gets
# SCHED_FIFO, and each says so; the comparison still runs.
set -euo pipefail

period_us=1000
priority=80
duration_s=30
while [ $# -gt 0 ]; do
    case "$1" in
        --period-us) period_us="$2"; shift 2 ;;
        --priority) priority="$2"; shift 2 ;;
        --duration-s) duration_s="$2"; shift 2 ;;
        -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
for value in "$period_us" "$priority" "$duration_s"; do
    [[ "$value" =~ ^[1-9][0-9]*$ ]] || { echo "not a positive integer: $value" >&2; exit 2; }
done

# scarad's histogram range (daemon/src/status.rs, HISTOGRAM_RANGE_US): the same bins.
histogram_us=20000

cd "$(dirname "$0")/.."
scarad="${SCARAD:-target/release/scarad}"
if [ ! -x "$scarad" ]; then
    echo "building $scarad" >&2
    cargo build --release -p scarad >&2
fi
if ! command -v cyclictest > /dev/null; then
    if [ "$(id -u)" = 0 ]; then
        echo "installing rt-tests for cyclictest" >&2
        apt-get install -y rt-tests > /dev/null || { apt-get update > /dev/null && apt-get install -y rt-tests > /dev/null; }
    else
        echo "cyclictest is missing: apt-get install rt-tests (as root)" >&2
        exit 1
    fi
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

echo "machine: $(nproc) CPUs, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), kernel $(uname -r); $(date -u +%FT%TZ)"
echo "period ${period_us} µs, SCHED_FIFO priority ${priority}, ${duration_s} s each, one after the other"
cyclictest -m -p "$priority" -i "$period_us" -t1 -D "$duration_s" -h "$histogram_us" -q > "$work/cyclictest.txt"
"$scarad" latency --period "${period_us}us" --priority "$priority" --duration "${duration_s}s" --json > "$work/scarad.json"

python3 - "$work/cyclictest.txt" "$work/scarad.json" <<'PY'
import json, math, sys

def cyclictest_summary(path):
    bins, counts = {}, {}
    for line in open(path):
        if line.startswith("#"):
            key, _, value = line[1:].partition(":")
            counts[key.strip()] = value.split()
        elif line.strip():
            b, n = line.split()[:2]
            bins[int(b)] = int(n)
    samples = int(counts["Total"][0])
    max_us = float(counts["Max Latencies"][0])
    def percentile(p):
        rank, seen = max(1, math.ceil(p * samples)), 0
        for b in sorted(bins):
            seen += bins[b]
            if seen >= rank:
                return min(b + 1.0, max_us)
        return max_us  # in the overflow
    return {
        "samples": samples,
        "min_us": float(counts["Min Latencies"][0]),
        "mean_us": float(counts["Avg Latencies"][0]),
        "p50_us": percentile(0.5),
        "p99_us": percentile(0.99),
        "p999_us": percentile(0.999),
        "max_us": max_us,
        "overruns": int(counts["Histogram Overflows"][0]),
    }

c = cyclictest_summary(sys.argv[1])
report = json.load(open(sys.argv[2]))
s = dict(report["latency"], overruns=report["overruns"])
line = "{:<11} samples {samples:>7}  min {min_us:6.1f}  mean {mean_us:6.1f}  p50 {p50_us:5.0f}  p99 {p99_us:5.0f}  p99.9 {p999_us:5.0f}  max {max_us:7.1f}  {over}"
print("wake-up latency (µs)")
print(line.format("cyclictest", over="over {} µs: {}".format(20000, c["overruns"]), **c))
print(line.format("scarad", over="overruns: {}".format(s["overruns"]), **s))
p99, mx = s["p99_us"] / c["p99_us"], s["max_us"] / c["max_us"]
print("scarad / cyclictest: p99 {:.2f}×, max {:.2f}× ({} paper-line moves, {} faults during scarad's run)".format(
    p99, mx, report["moves"], report["faults"]))
print("p99 within 1.5× of cyclictest's: {}".format("yes" if p99 <= 1.5 else "NO"))
PY
