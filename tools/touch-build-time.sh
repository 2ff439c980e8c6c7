#!/usr/bin/env bash
# How long `cargo build` (debug) takes after one source file is touched,
# for two checkouts in turn (A B A B ...), so that a layout change is
# measured before and after on the same machine in the same run (issue 26).
# Each checkout builds once first, uncounted; each round then touches its
# file and times its build. Prints every round and the medians.
#
# With EDIT=1 each round changes the file's text instead (a comment line
# appended, a new one each round; the file is put back at the end), as an
# edit does: rustc's incremental cache then sees a changed file.
#
#   [EDIT=1] tools/touch-build-time.sh ROUNDS TREE_A FILE_A TREE_B FILE_B
#   e.g. tools/touch-build-time.sh 3 /tmp/before daemon/src/api/preview.rs \
#            /tmp/after api/src/preview.rs
set -euo pipefail
[ $# -eq 5 ] || { sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
rounds=$1
trees=("$2" "$4")
files=("$3" "$5")
for i in 0 1; do
    [ -f "${trees[$i]}/${files[$i]}" ] || { echo "no ${files[$i]} in ${trees[$i]}" >&2; exit 2; }
    (cd "${trees[$i]}" && cargo build --quiet)
done
for i in 0 1; do cp "${trees[$i]}/${files[$i]}" "${trees[$i]}/${files[$i]}.orig"; done
restore() { for i in 0 1; do mv -f "${trees[$i]}/${files[$i]}.orig" "${trees[$i]}/${files[$i]}"; done; }
trap restore EXIT
build_s() {
    local t0
    if [ "${EDIT:-0}" = 1 ]; then
        echo "// touch-build-time edit $(date +%s%N)" >>"$1/$2"
    else
        touch "$1/$2"
    fi
    t0=$(date +%s.%N)
    (cd "$1" && cargo build --quiet)
    awk -v s="$t0" -v e="$(date +%s.%N)" 'BEGIN { printf "%.1f", e - s }'
}
declare -a times_a times_b
for round in $(seq 1 "$rounds"); do
    a=$(build_s "${trees[0]}" "${files[0]}")
    b=$(build_s "${trees[1]}" "${files[1]}")
    times_a+=("$a")
    times_b+=("$b")
    echo "round $round: A ${a} s, B ${b} s, A/B $(awk -v a="$a" -v b="$b" 'BEGIN { printf "%.2f", a / b }')"
done
median() { printf '%s\n' "$@" | sort -g | awk '{ v[NR] = $1 } END { print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2 }'; }
range() { printf '%s\n' "$@" | sort -g | sed -n '1p;$p' | paste -sd- -; }
echo "A ${trees[0]} ${files[0]}: median $(median "${times_a[@]}") s (range $(range "${times_a[@]}") s)"
echo "B ${trees[1]} ${files[1]}: median $(median "${times_b[@]}") s (range $(range "${times_b[@]}") s)"
