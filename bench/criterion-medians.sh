#!/bin/bash
# Prints the median of every criterion benchmark's last run (target/criterion/*/*/new), in
# the unit that suits it: `cargo bench` prints the mean's confidence interval, not the median.
#
#   bench/criterion-medians.sh [GROUP...]     e.g. controller_step daemon_cycle
set -euo pipefail
cd "$(dirname "$0")/../target/criterion"
python3 - "$@" <<'PY'
import json, pathlib, sys
groups = sys.argv[1:]
for estimates in sorted(pathlib.Path(".").glob("*/*/new/estimates.json")):
    group, bench = estimates.parts[0], estimates.parts[1]
    if groups and group not in groups:
        continue
    e = json.loads(estimates.read_text())
    ns, (lo, hi) = e["median"]["point_estimate"], (e["median"]["confidence_interval"][k] for k in ("lower_bound", "upper_bound"))
    unit, scale = ("µs", 1e3) if ns >= 1e3 else ("ns", 1.0)
    print(f"{group}/{bench:<14} median {ns / scale:8.2f} {unit}  (95 % CI {lo / scale:.2f}–{hi / scale:.2f})")
PY
