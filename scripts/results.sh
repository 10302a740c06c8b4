#!/usr/bin/env bash
# Runs the training examples and compares each one's report.json with the
# figures recorded in docs/results.md: prints a table of deltas and exits 1
# when a figure has moved the wrong way by more than its recorded spread, or
# is missing. Not part of CI (it trains networks for about an hour); run it
# before resolving an issue that touches kernels, data or training
# (docs/development.md).
#
#   scripts/results.sh                      every example in docs/results.md
#   scripts/results.sh train_densefusion    only these examples
#   scripts/results.sh --no-run [EXAMPLE…]  compare the report.json files an
#                                           earlier run left, train nothing
#
# Needs python3 (standard library only) to read the JSON and the table.
set -euo pipefail
cd "$(dirname "$0")/.."

run=1
if [ "${1:-}" = "--no-run" ]; then
    run=0
    shift
fi

table=docs/results.md
if [ ! -f "$table" ]; then
    echo "results.sh: $table is missing" >&2
    exit 2
fi

# The examples named in the table's rows, in order, unless given.
if [ "$#" -gt 0 ]; then
    examples=("$@")
else
    mapfile -t examples < <(awk -F'|' '/^\| `[a-z_0-9]+` \| `/ { gsub(/[` ]/, "", $2); print $2 }' "$table" | awk '!seen[$0]++')
fi
if [ "${#examples[@]}" -eq 0 ]; then
    echo "results.sh: no recorded figures in $table" >&2
    exit 2
fi

if [ "$run" = 1 ]; then
    cargo build --release --examples
    for ex in "${examples[@]}"; do
        echo "== $ex"
        start=$(date +%s)
        if ! "./target/release/examples/$ex" >"target/results-$ex.log" 2>&1; then
            echo "results.sh: $ex failed; its output is in target/results-$ex.log" >&2
            tail -20 "target/results-$ex.log" >&2
            exit 1
        fi
        echo "   $(($(date +%s) - start)) s"
    done
fi

python3 - "$table" "${examples[@]}" <<'PY'
import glob, json, math, re, sys

table, wanted = sys.argv[1], sys.argv[2:]
# | `example` | `figure` | recorded | spread | higher/lower | ...
row = re.compile(r"^\|\s*`([a-z_0-9]+)`\s*\|\s*`([^`]+)`\s*\|\s*([-0-9.]+)\s*\|\s*([0-9.]+)\s*\|\s*(higher|lower)\s*\|")
recorded = []
for line in open(table, encoding="utf-8"):
    m = row.match(line)
    if m and m.group(1) in wanted:
        recorded.append((m.group(1), m.group(2), float(m.group(3)), float(m.group(4)), m.group(5)))

reports = {}
for path in glob.glob("target/posekit-examples/*/report.json"):
    try:
        with open(path, encoding="utf-8") as f:
            r = json.load(f)
        reports[r["example"]] = (path, r)
    except (OSError, ValueError, KeyError) as e:
        print(f"results.sh: {path}: {e}", file=sys.stderr)

def number(v):
    if v is None:
        return math.nan
    if v == "inf":
        return math.inf
    if v == "-inf":
        return -math.inf
    return float(v)

failed = 0
print("| example | figure | recorded | spread | now | delta | |")
print("|---|---|---:|---:|---:|---:|---|")
for example, name, value, spread, better in recorded:
    if example not in reports:
        print(f"| {example} | {name} | {value:g} | {spread:g} | — | — | **no report.json** |")
        failed += 1
        continue
    figures = reports[example][1].get("figures", {})
    if name not in figures:
        print(f"| {example} | {name} | {value:g} | {spread:g} | — | — | **missing** |")
        failed += 1
        continue
    now = number(figures[name])
    delta = now - value
    worse = -delta if better == "higher" else delta
    bad = not math.isfinite(now) or worse > spread
    failed += bad
    verdict = "**worse**" if bad else ("better" if worse < -spread else "ok")
    print(f"| {example} | {name} | {value:g} | {spread:g} | {now:.2f} | {delta:+.2f} | {verdict} |")
for example in wanted:
    if example in reports:
        path, r = reports[example]
        print(f"\n{example}: {path}, {number(r.get('seconds')):.0f} s")
if failed:
    print(f"\n{failed} figure(s) worse than recorded beyond their spread, or missing", file=sys.stderr)
    sys.exit(1)
print("\nevery figure within its recorded spread")
PY
