#!/usr/bin/env bash
# Regenerates every figure table in docs/ from the benches' and reports' own
# output: docs/regen-figures.sh [--quick] [BENCH...]
#
# Each bench prints a machine-readable summary line (`BENCH_JSON {...}`);
# this script runs the benches (the GigE receive and relight benches five
# times each, for the spread), adds the load average at the start of each
# run to its line, and hands the lines to `lightstage report benches`, which
# writes each bench's table (median, min, max per figure, the date and the
# machine) between `<!-- figures:BENCH begin -->` and `... end -->` in the
# markdown. Then the reports (`lightstage report ... --docs docs`, the
# simulator's render_report, `lightstage nodes table` and `nodes plan
# --picture`) rewrite docs/results/ and their findings blocks. Re-running
# replaces the blocks.
#
# --quick: every bench in its short mode, once, against a copy of docs/ in
# a temporary directory (the real docs are not touched): a check of the
# script itself, in a few minutes once built.
#
# BENCH...: only these benches (names as in the `bench`/`example` lines
# below, e.g. `render ingest`), and no reports; `lightstage report
# benches` then rewrites only their blocks and leaves the others as they
# are.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"

all=(gige_receive dmx_send relight led_bus frame_clock preview render plan nodes ingest u3v_stream_bench jobs)
quick=0
if [[ "${1:-}" == "--quick" ]]; then
    quick=1
    shift
fi
only=("$@")
for name in "${only[@]}"; do
    if [[ " ${all[*]} " != *" $name "* ]]; then
        echo "usage: docs/regen-figures.sh [--quick] [BENCH...], BENCH one of: ${all[*]}" >&2
        exit 2
    fi
done
# want NAME: whether this run includes the bench NAME.
want() {
    ((${#only[@]} == 0)) || [[ " ${only[*]} " == *" $1 "* ]]
}

work=$(mktemp -d)
if ((quick)); then
    docs="$work/docs"
    cp -r docs "$docs"
    runs=1
    u3v_runs=1
    bench_args=(--quick)
else
    docs=docs
    runs=5
    u3v_runs=3
    bench_args=()
fi
summaries="$work/summaries.txt"
log="$work/benches.log"
: >"$summaries"

echo "regen-figures: $(date -u '+%Y-%m-%d %H:%M UTC'), nproc $(nproc)," \
    "$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')," \
    "load average $(cut -d' ' -f1-3 /proc/loadavg); output in $work"

# collect NAME N COMMAND...: runs COMMAND (given the bench arguments) N
# times, keeps its BENCH_JSON line(s) with the load average at the start.
collect() {
    local name=$1 n=$2 i load
    shift 2
    for ((i = 1; i <= n; i++)); do
        load=$(cut -d' ' -f1-3 /proc/loadavg)
        echo "== $name run $i/$n, load average $load"
        "$@" | tee -a "$log" |
            { grep '^BENCH_JSON ' || { echo "$name printed no BENCH_JSON line" >&2; exit 1; }; } |
            sed "s/^BENCH_JSON {/BENCH_JSON {\"load_average\":\"$load\",/" >>"$summaries"
    done
}

# bench CRATE NAME RUNS [ARGS...]: runs a cargo bench (harness = false)
# with the bench arguments, then ARGS.
bench() {
    local crate=$1 name=$2 n=$3
    shift 3
    want "$name" || return 0
    cargo bench -q -p "$crate" --bench "$name" --no-run
    collect "$name" "$n" cargo bench -q -p "$crate" --bench "$name" -- "${bench_args[@]}" "$@"
}

# example CRATE NAME RUNS: the same for a release example.
example() {
    local crate=$1 name=$2 n=$3
    want "$name" || return 0
    cargo build -q --release -p "$crate" --example "$name"
    collect "$name" "$n" cargo run -q --release -p "$crate" --example "$name" -- "${bench_args[@]}"
}

bench lightstage-drivers gige_receive "$runs"
bench lightstage-drivers dmx_send "$runs"
bench lightstage-dataset relight "$runs"
bench lightstage-simulator led_bus 1
bench lightstage-capture frame_clock 1
bench lightstage-api preview 1
# render and ingest run once (they report medians of their own
# repetitions); plan's `--summary` skips criterion (medians of 5). ingest
# goes last: its writes and its 140-camera soak leave the load average
# high for whatever follows.
bench lightstage-simulator render 1
bench lightstage-patterns plan 1 --summary
example lightstage-simulator u3v_stream_bench "$u3v_runs"
# nodes repeats its own pairs of captures (single process, then split).
bench lightstage-daemon nodes 1
bench lightstage-capture ingest 1
# jobs: Slurm against the local executor; needs tests/slurm/start-slurm.sh
# (without a cluster it measures the local executor only).
bench lightstage-daemon jobs 1

cargo build -q --release -p lightstage-daemon
lightstage() { cargo run -q --release -p lightstage-daemon -- "$@"; }
lightstage report benches --summaries "$summaries" --out "$docs"
if ((${#only[@]} > 0)); then
    if ((quick)); then
        echo "quick run: the regenerated copy is $docs; it differs from docs/ in:"
        diff -rq docs "$docs" || true
    fi
    echo "regen-figures: done (only ${only[*]}, no reports); bench output in $log"
    exit 0
fi
for kind in envmap-resolution pattern-family pattern-study relight-cost; do
    echo "== report $kind"
    lightstage report "$kind" --out "$docs/results" --docs "$docs"
done
# Capture nodes on paper (docs/scale.md): the node-shape table and the
# assignment picture. Arithmetic over the model and the dome, not timings:
# the same inputs give the same output on any machine.
echo "== nodes table"
lightstage nodes table --dome sim \
    --shape '2x10 GbE, 1 SATA SSD (0.5 GB/s), 8 cores=20,4,8' \
    --shape '25 GbE, 1 NVMe (3 GB/s), 16 cores=25,24,16' \
    --shape '25 GbE, 2 NVMe RAID 0 (6 GB/s), 16 cores=25,48,16' \
    --shape '100 GbE, 4 NVMe RAID 0 (12 GB/s), 32 cores=100,96,32' \
    --docs "$docs"
echo "== nodes plan --picture"
lightstage nodes plan --dome sim --nic-gbps 100 --disk-gbps 96 --cores 32 --nodes 3 \
    --picture "$docs/results/node-assignment.png"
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
