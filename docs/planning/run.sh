#!/usr/bin/env bash
# The paper's planning evaluation: RRT, SST, NLP-RRT* and S3F-RRT* (the
# shipped models) on the same problems, then `s3f report`.
#
#   docs/planning/run.sh N T_CAR T_QUAD [OUT]
#
# N problems per set, T_CAR seconds per run for the car and the trailer,
# T_QUAD for the quadrotor; everything goes under OUT (default
# data/planning):
#   OUT/problems/SET/   problems.txt and its maps (`s3f problems`)
#   OUT/bench/SET/      PLANNER.csv and PLANNER-trace.csv (`s3f bench`)
#   OUT/report/         table.md, table.csv, best-cost.csv, .svg, .png (`s3f report`)
# SET is dubins, trailer, quadrotor (generated maps, 5 of them) and
# barn-dubins, barn-trailer (5 real BARN grids, left edge to right edge).
#
# Run from the repository's root. Environment: S3F (the binary, default
# target/release/s3f), SEED (problems, default 777), PLANNER_SEED (default
# 1), JOBS (benches at a time, default 2: one planner per core; a bench is
# single-threaded and counts its budget in its thread's CPU time), PLANNERS
# (default "rrt sst nlp-rrt* s3f-rrt*"), SETS (default all five),
# MODEL_DIR (S3F-RRT*'s models, MODEL_DIR/ROBOT.s3f; default: the CLI's,
# models/ROBOT-plan.s3f where shipped, else models/ROBOT.s3f), VARIANTS
# (S3F-RRT* variants for the ablation, a line each, LABEL=ARGS, e.g.
# "s3f-rrt* metric=--near metric"; ARGS are `s3f bench` flags).
#
# Resumable: a bench writes PLANNER.csv.part and is renamed when done, so a
# bench whose CSV holds N rows and has its trace is skipped on a rerun; a
# problems file that already holds N problems is kept.
set -euo pipefail

if [ $# -lt 3 ]; then
    echo "usage: $0 N T_CAR T_QUAD [OUT]" >&2
    exit 2
fi
N=$1
T_CAR=$2
T_QUAD=$3
OUT=${4:-data/planning}
S3F=${S3F:-target/release/s3f}
SEED=${SEED:-777}
PLANNER_SEED=${PLANNER_SEED:-1}
JOBS=${JOBS:-2}
PLANNERS=${PLANNERS:-rrt sst nlp-rrt* s3f-rrt*}
SETS=${SETS:-dubins trailer quadrotor barn-dubins barn-trailer}
VARIANTS=${VARIANTS:-}
MODEL_DIR=${MODEL_DIR:-}

if [ ! -x "$S3F" ]; then
    echo "no s3f binary at $S3F: cargo build --release -p host-tools --bin s3f, or set S3F" >&2
    exit 2
fi

# Problems in a problems file: its lines that are not blank or comments.
count_problems() {
    grep -cv '^[[:space:]]*\(#\|$\)' "$1" || true
}

robot_of() {
    echo "${1#barn-}"
}

limit_of() {
    if [ "$(robot_of "$1")" = quadrotor ]; then echo "$T_QUAD"; else echo "$T_CAR"; fi
}

for set in $SETS; do
    dir="$OUT/problems/$set"
    if [ -f "$dir/problems.txt" ] && [ "$(count_problems "$dir/problems.txt")" = "$N" ]; then
        echo "problems $set: kept ($dir/problems.txt)"
        continue
    fi
    rm -rf "$dir"
    case $set in
        barn-*) "$S3F" problems --robot "$(robot_of "$set")" --count "$N" --seed "$SEED" \
                    --barn-maps 5 --out "$dir" ;;
        *) "$S3F" problems --robot "$set" --count "$N" --maps 5 --seed "$SEED" --out "$dir" ;;
    esac
done

# One bench: SET LABEL PLANNER [ARGS...]; LABEL names the CSVs' planner
# column and the files (spelling * as -star and spaces as -).
bench_one() {
    local set=$1 label=$2 planner=$3
    shift 3
    local name=${label//\*/-star}
    name=${name// /-}
    local dir="$OUT/bench/$set"
    local csv="$dir/$name.csv" trace="$dir/$name-trace.csv"
    if [ -f "$csv" ] && [ -f "$trace" ] && [ "$(($(wc -l < "$csv") - 1))" = "$N" ]; then
        echo "bench $set $label: complete, skipped"
        return 0
    fi
    mkdir -p "$dir"
    local t
    t=$(limit_of "$set")
    echo "bench $set $label: $N problems, $t s each ($(date -u +%H:%M:%S))"
    # $MODEL_DIR/ROBOT.s3f, if set, when a variant names no model of its
    # own; else the CLI's default (models/ROBOT-plan.s3f, else ROBOT.s3f).
    local model=()
    case " $* " in
        *" --model "*) ;;
        *) if [ "$planner" = "s3f-rrt*" ] && [ -n "$MODEL_DIR" ]; then
               model=(--model "$MODEL_DIR/$(robot_of "$set").s3f")
           fi ;;
    esac
    "$S3F" bench --planner "$planner" --label "$label" "${model[@]}" "$@" \
        --problems "$OUT/problems/$set/problems.txt" \
        --time "$t" --seed "$PLANNER_SEED" --out "$csv.part" --trace "$trace.part" \
        > "$dir/$name.log" 2>&1 || {
        echo "bench $set $label failed: see $dir/$name.log" >&2
        return 1
    }
    mv "$trace.part" "$trace"
    mv "$csv.part" "$csv"
    echo "bench $set $label: $(tail -n 2 "$dir/$name.log" | head -n 1)"
}
export -f bench_one limit_of robot_of
export OUT N T_CAR T_QUAD S3F PLANNER_SEED MODEL_DIR

read -r -a PLANNER_LIST <<< "$PLANNERS"
# Every bench as a line: SET, LABEL, PLANNER, ARGS..., tab-separated.
{
    for set in $SETS; do
        for planner in "${PLANNER_LIST[@]}"; do
            printf '%s\t%s\t%s\n' "$set" "$planner" "$planner"
        done
        if [ -n "$VARIANTS" ]; then
            while IFS= read -r v; do
                [ -n "$v" ] || continue
                label=${v%%=*}
                read -r -a args <<< "${v#*=}"
                printf '%s\t%s\ts3f-rrt*' "$set" "$label"
                printf '\t%s' "${args[@]}"
                printf '\n'
            done <<< "$VARIANTS"
        fi
    done
} | xargs -d '\n' -P "$JOBS" -n 1 bash -c 'IFS=$'"'"'\t'"'"' read -r -a f <<< "$1"; bench_one "${f[@]}"' _

"$S3F" report --dir "$OUT/bench" --out "$OUT/report" \
    --limit "dubins=$T_CAR,trailer=$T_CAR,quadrotor=$T_QUAD,barn-dubins=$T_CAR,barn-trailer=$T_CAR"
