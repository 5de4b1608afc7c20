#!/usr/bin/env bash
# Runs the cargo-fuzz targets one after the other, SECONDS each (default 180),
# at the lowest CPU priority, on one core (one libFuzzer job): docs/fuzzing.md.
#   fuzz/run.sh [SECONDS] [TARGET...]
# The seed corpora are written first from the project's own writers
# (fuzz/seeds/TARGET); what the fuzzer finds goes to fuzz/corpus/TARGET, a crash
# to fuzz/artifacts/TARGET; the log of each run (libFuzzer's final statistics
# at its end) to fuzz/logs/TARGET.log.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-180}
shift || true
if [ $# -gt 0 ]; then
  targets=("$@")
else
  targets=(envelope teleprogram_toml scenario_toml camera_json dem_geotiff pfm gray_image records)
fi
rm -rf fuzz/seeds
nice -n 19 cargo run -q -p vap-tests --example fuzz_seeds -- fuzz/seeds
mkdir -p fuzz/logs
# cargo-fuzz passes -Z flags (AddressSanitizer, coverage passes): on a stable
# toolchain RUSTC_BOOTSTRAP lets them through.
export RUSTC_BOOTSTRAP=1
nice -n 19 cargo fuzz build
bin=fuzz/target/x86_64-unknown-linux-gnu/release
for t in "${targets[@]}"; do
  mkdir -p "fuzz/corpus/$t"
  echo "== $t: ${secs} s"
  status=0
  # What `cargo fuzz run` would run, without a cargo process around it.
  mkdir -p "fuzz/artifacts/$t"
  nice -n 19 "$bin/$t" -artifact_prefix="fuzz/artifacts/$t/" -max_total_time="$secs" -timeout=10 \
    -print_final_stats=1 "fuzz/corpus/$t" "fuzz/seeds/$t" >"fuzz/logs/$t.log" 2>&1 || status=$?
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "fuzz/logs/$t.log" | grep -o '[0-9]*$' || true)
  corpus=$(find "fuzz/corpus/$t" -type f | wc -l)
  echo "$t: exit $status, ${execs:-?} executions, corpus $corpus files"
  if [ "$status" -ne 0 ]; then
    grep -m1 -A3 'panicked at\|ERROR: libFuzzer\|SUMMARY' "fuzz/logs/$t.log" || true
  fi
done
