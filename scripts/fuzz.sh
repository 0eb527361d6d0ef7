#!/usr/bin/env bash
# Coverage-guided fuzzing of every decoder of outside bytes, with libFuzzer on the stable toolchain: the
# targets in fuzz/ are built with LLVM's sanitizer-coverage instrumentation (the flags cargo-fuzz passes),
# debug assertions and overflow checks, into fuzz/target. docs/fuzzing.md lists the targets.
#
#   scripts/fuzz.sh build                 the instrumented build of every target
#   scripts/fuzz.sh seeds                 rewrite the seed inputs in fuzz/corpus/<target>/seed-*
#   scripts/fuzz.sh run [RUNS] [TARGET..] fuzz each target (all by default) for RUNS inputs (1000000),
#                                         growing a working corpus in fuzz/target/corpus/<target>; one
#                                         summary line per target, also in fuzz/target/summary.tsv
#   scripts/fuzz.sh merge [TARGET..]      minimise the working corpus into fuzz/corpus/<target> (committed):
#                                         the smallest inputs of the minimised set, up to 512 KiB a target
#                                         ($HIPPO_FUZZ_CORPUS_BYTES), beside the seeds and regressions
#   scripts/fuzz.sh ci [SECONDS]          build, replay every committed input, then fuzz each target for
#                                         SECONDS (20); fails on any crash
#
# A crash leaves its input in fuzz/artifacts/<target>/; rerun it with
#   fuzz/target/x86_64-unknown-linux-gnu/release/<target> fuzz/artifacts/<target>/crash-...
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
scripts/setup.sh >/dev/null

TARGETS=(episode wire_episode replay_log checkpoint snapshot ipc_request config)
triple=$(rustc -vV | sed -n 's/^host: //p')
bin_dir=fuzz/target/$triple/release

build() {
  # --target keeps the instrumentation off build scripts and proc macros.
  RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cforce-frame-pointers" \
    cargo build --release --locked --quiet --manifest-path fuzz/Cargo.toml --target "$triple" --bins
}

# fuzz TARGET ARGS..: one libFuzzer run with the limits every run uses; prints its summary line.
fuzz() {
  local t=$1; shift
  mkdir -p "fuzz/artifacts/$t" "fuzz/target/corpus/$t" "fuzz/target/logs"
  local log=fuzz/target/logs/$t.log
  local start=$SECONDS rc=0
  "$bin_dir/$t" -rss_limit_mb=2048 -malloc_limit_mb=1024 -timeout=10 -print_final_stats=1 \
    -artifact_prefix="fuzz/artifacts/$t/" "$@" "fuzz/target/corpus/$t" "fuzz/corpus/$t" >"$log" 2>&1 || rc=$?
  local runs cov
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | cut -d' ' -f2)
  local corpus
  corpus=$(find "fuzz/target/corpus/$t" "fuzz/corpus/$t" -type f | wc -l)
  local secs=$((SECONDS - start))
  printf '%s\t%s\t%s\t%s\t%s\t%s\n' "$t" "${runs:-0}" "$secs" "${cov:-0}" "$corpus" \
    "$([[ $rc == 0 ]] && echo ok || echo "FAILED (exit $rc, see $log)")"
  [[ $rc == 0 ]] || { tail -40 "$log" >&2; return 1; }
}

header() { printf 'target\tinputs\tseconds\tcoverage\tcorpus\tresult\n'; }

cmd=${1:-help}
[[ $# -gt 0 ]] && shift
case "$cmd" in
  build)
    build ;;
  seeds)
    build
    HIPPO_FUZZ_SEEDS=fuzz/corpus "$bin_dir/seeds" ;;
  run)
    runs=${1:-1000000}; [[ $# -gt 0 ]] && shift
    targets=("$@"); [[ ${#targets[@]} -gt 0 ]] || targets=("${TARGETS[@]}")
    build
    mkdir -p fuzz/target
    { header; for t in "${targets[@]}"; do fuzz "$t" -runs="$runs"; done; } | tee fuzz/target/summary.tsv ;;
  merge)
    targets=("$@"); [[ ${#targets[@]} -gt 0 ]] || targets=("${TARGETS[@]}")
    build
    for t in "${targets[@]}"; do
      fresh=fuzz/target/merged/$t
      rm -rf "$fresh"; mkdir -p "$fresh" fuzz/target/logs "fuzz/target/corpus/$t"
      "$bin_dir/$t" -merge=1 -rss_limit_mb=2048 "$fresh" "fuzz/corpus/$t" "fuzz/target/corpus/$t" \
        >"fuzz/target/logs/$t.merge.log" 2>&1
      # Seeds and regressions stay under their names; the rest of the minimised corpus joins them.
      find "fuzz/corpus/$t" -type f ! -name 'seed-*' ! -name 'regression-*' -delete
      # Smallest first, up to the byte budget per target, so the committed corpora stay small.
      budget=${HIPPO_FUZZ_CORPUS_BYTES:-524288}
      used=$(cat "fuzz/corpus/$t"/* | wc -c)
      for f in $(ls -Sr "$fresh"); do
        f=$fresh/$f
        [[ -s $f ]] || continue
        size=$(stat -c %s "$f")
        (( used + size <= budget )) || break
        used=$((used + size))
        dup=$(for s in "fuzz/corpus/$t"/seed-* "fuzz/corpus/$t"/regression-*; do
          [[ -e $s ]] && cmp -s "$f" "$s" && echo y && break
        done || true)
        [[ -n $dup ]] || cp "$f" "fuzz/corpus/$t/"
      done
      echo "$t: $(find "fuzz/corpus/$t" -type f | wc -l) inputs in fuzz/corpus/$t"
    done ;;
  ci)
    seconds=${1:-20}
    build
    mkdir -p fuzz/target
    header
    for t in "${TARGETS[@]}"; do
      mkdir -p "fuzz/artifacts/$t"
      # Every committed input (seeds and the minimised corpora, regressions among them) once, then fuzzing.
      "$bin_dir/$t" -runs=0 -rss_limit_mb=2048 -artifact_prefix="fuzz/artifacts/$t/" "fuzz/corpus/$t" >"fuzz/target/$t.replay.log" 2>&1 \
        || { echo "$t: a committed input fails" >&2; tail -40 "fuzz/target/$t.replay.log" >&2; exit 1; }
      fuzz "$t" -max_total_time="$seconds"
    done ;;
  help|-h|--help)
    sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//' ;;
  *)
    echo "fuzz.sh: unknown command '$cmd'" >&2; exit 2 ;;
esac
