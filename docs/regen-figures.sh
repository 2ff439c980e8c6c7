#!/usr/bin/env bash
# Regenerates every figure table in docs/ from the benches' and reports' own
# output: docs/regen-figures.sh [--quick]
#
# Each bench prints a machine-readable summary line (`BENCH_JSON {...}`);
# this script runs the benches (the GigE receive and relight benches five
# times each, for the spread), adds the load average at the start of each
# run to its line, and hands the lines to `lightstage report benches`, which
# writes each bench's table (median, min, max per figure, the date and the
# machine) between `<!-- figures:BENCH begin -->` and `... end -->` in the
# markdown. Then the reports (`lightstage report ... --docs docs`, the
# simulator's render_report) rewrite docs/results/ and their findings
# blocks. Re-running replaces the blocks.
#
# --quick: every bench in its short mode, once, against a copy of docs/ in
# a temporary directory (the real docs are not touched): a check of the
# script itself, in a few minutes once built.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

quick=0
if [[ "${1:-}" == "--quick" ]]; then
    quick=1
elif [[ $# -gt 0 ]]; then
    echo "usage: docs/regen-figures.sh [--quick]" >&2
    exit 2
fi

work=$(mktemp -d)
if ((quick)); then
    docs="$work/docs"
    cp -r docs "$docs"
    runs=1
    bench_args=(--quick)
else
    docs=docs
    runs=5
    bench_args=()
fi
summaries="$work/summaries.txt"
log="$work/benches.log"
: >"$summaries"

echo "regen-figures: $(date -u '+%Y-%m-%d %H:%M UTC'), nproc $(nproc)," \
    "$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')," \
    "load average $(cut -d' ' -f1-3 /proc/loadavg); output in $work"

# bench CRATE NAME RUNS: runs a bench, keeps its BENCH_JSON line(s).
bench() {
    local crate=$1 name=$2 n=$3 i load
    cargo bench -q -p "$crate" --bench "$name" --no-run
    for ((i = 1; i <= n; i++)); do
        load=$(cut -d' ' -f1-3 /proc/loadavg)
        echo "== $name run $i/$n, load average $load"
        cargo bench -q -p "$crate" --bench "$name" -- "${bench_args[@]}" | tee -a "$log" |
            { grep '^BENCH_JSON ' || { echo "$name printed no BENCH_JSON line" >&2; exit 1; }; } |
            sed "s/^BENCH_JSON {/BENCH_JSON {\"load_average\":\"$load\",/" >>"$summaries"
    done
}

bench lightstage-drivers gige_receive "$runs"
bench lightstage-dataset relight "$runs"
bench lightstage-simulator led_bus 1
bench lightstage-daemon frame_clock 1
bench lightstage-daemon preview 1

cargo build -q --release -p lightstage-daemon
lightstage() { cargo run -q --release -p lightstage-daemon -- "$@"; }
lightstage report benches --summaries "$summaries" --out "$docs"
for kind in envmap-resolution pattern-family relight-cost; do
    echo "== report $kind"
    lightstage report "$kind" --out "$docs/results" --docs "$docs"
done
echo "== render_report"
if ((quick)); then
    cargo run -q --release -p lightstage-simulator --example render_report -- "$docs/results" --gallery-only
else
    cargo run -q --release -p lightstage-simulator --example render_report -- "$docs/results"
fi

if ((quick)); then
    echo "quick run: the regenerated copy is $docs; it differs from docs/ in:"
    diff -rq docs "$docs" || true
fi
echo "regen-figures: done; bench output in $log"
