#!/usr/bin/env bash
# The whole test suite: libtorch set-up (idempotent), then every test of the workspace in
# release mode (shares the launcher's build; the numerical tests need optimised code).
# Tests that read ../shared skip cleanly where it is absent.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$ROOT/scripts/setup-libtorch.sh"
# shellcheck source=/dev/null
source "$ROOT/.libtorch/env.sh"
cd "$ROOT"
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
# Where ../shared is here (CI has it), the tests that read it must find it: a wrong path in a
# test would otherwise turn it into a silent skip that counts as a pass.
if [ -d "$ROOT/../shared" ]; then
  export SYMGRASP_SHARED_REQUIRED=1
  echo "../shared is present: the tests that read it must find their data"
else
  echo "../shared is absent: the tests that read it skip"
fi
# cargo's first rustc probe reads /dev/null as Rust source: where /dev/null is a plain file that
# still holds text (the set-up empties it when it can), say so instead of failing in rustc.
[ ! -s /dev/null ] || { echo "test: /dev/null is a plain file holding text, which cargo's rustc probe would compile; empty it (: > /dev/null)" >&2; exit 1; }
cargo test --release --workspace "$@" 2>&1 | tee "$log"
# the command contract other checks rely on
"$ROOT/symgrasp" equi check --json > /dev/null
echo "symgrasp equi check: ok"
sim_out="$("$ROOT/symgrasp" sim heuristic --attempts 20 --seed 1 --json)"
for key in attempts success_rate median_ms_per_attempt resets; do
  grep -q "\"$key\"" <<<"$sim_out" || { echo "symgrasp sim heuristic: no \"$key\" in $sim_out" >&2; exit 1; }
done
# The heuristic grasper lifts almost everything on the default scene (1.0 here at seed 1):
# below 0.7 the gripper or the scene is broken, whatever the keys say.
grep -q '"attempts":20,' <<<"$sim_out" && awk -v r="$(grep -o '"success_rate":[0-9.e-]*' <<<"$sim_out" | cut -d: -f2)" 'BEGIN { exit !(r >= 0.7) }' \
  || { echo "symgrasp sim heuristic: want 20 attempts at success rate >= 0.7 in $sim_out" >&2; exit 1; }
render_dir="$(mktemp -d)"
trap 'rm -f "$log"; rm -rf "$render_dir"' EXIT
"$ROOT/symgrasp" sim render --seed 1 --out "$render_dir" > /dev/null
for img in heightmap rgb ids mask; do
  test -s "$render_dir/$img.png" || { echo "symgrasp sim render: no $img.png" >&2; exit 1; }
done
oracle_out="$("$ROOT/symgrasp" sim oracle --episodes 1 --candidates 8 --seed 1 --json)"
grep -q '"preview_mismatches":0[,}]' <<<"$oracle_out" && grep -q '"success_rate"' <<<"$oracle_out" \
  || { echo "symgrasp sim oracle: $oracle_out" >&2; exit 1; }
# The jittered oracle reports what its previews expected and the jitter it used; a negative
# jitter is refused by name.
jitter_out="$("$ROOT/symgrasp" sim oracle --episodes 1 --candidates 4 --seed 1 --jitter-px 0.5 --jitter-deg 2 --judge 2 --json)"
grep -q '"judged_rate"' <<<"$jitter_out" && grep -q '"jitter":{"deg":2.0,"px":0.5}' <<<"$jitter_out" \
  || { echo "symgrasp sim oracle --jitter-px: $jitter_out" >&2; exit 1; }
if bad="$("$ROOT/symgrasp" sim oracle --episodes 1 --jitter-px=-1 2>&1)"; then
  echo "symgrasp sim oracle accepted --jitter-px -1" >&2; exit 1
fi
grep -q -- '--jitter-px must be' <<<"$bad" || { echo "symgrasp sim oracle --jitter-px -1: $bad" >&2; exit 1; }
echo "symgrasp sim heuristic / render / oracle: ok"
# Kill a training run with SIGKILL after its first checkpoint, resume it, and check that it
# finishes with every grasp and evaluation point logged exactly once.
run_dir="$(mktemp -d)/run"
trap 'rm -f "$log"; rm -rf "$render_dir" "$(dirname "$run_dir")"' EXIT
"$ROOT/symgrasp" --threads 2 train --grasps 60 --eval-every 30 --eval-grasps 5 --seed 3 \
  --learner-config "$ROOT/scripts/testdata/tiny-learner.toml" --out "$run_dir" --no-progress > /dev/null 2>&1 &
train_pid=$!
# Wait while the run lives (up to 30 min): on a machine busy with other jobs the first
# checkpoint took more than the 5 min this loop allowed before.
for _ in $(seq 1 3600); do
  [ -f "$run_dir/checkpoint/state.json" ] && break
  kill -0 "$train_pid" 2>/dev/null || break
  sleep 0.5
done
kill -9 "$train_pid" 2>/dev/null || true
# Only a run that SIGKILL ended (status 137) tests the resume: one that had ended by itself
# before the kill would leave it untested.
train_rc=0
wait "$train_pid" 2>/dev/null || train_rc=$?
[ "$train_rc" = 137 ] || { echo "train: the run was not killed mid-way (exit status $train_rc)" >&2; exit 1; }
test -f "$run_dir/checkpoint/state.json" || { echo "train: no checkpoint before the kill" >&2; exit 1; }
# The grasps the checkpoint counts must come through the resume unchanged (their lines carry
# timings, so a run that started over would rewrite them).
saved=$(grep -o '"grasps_done":[0-9]*' "$run_dir/checkpoint/state.json" | cut -d: -f2)
[ "$saved" -gt 0 ] && [ "$saved" -lt 60 ] || { echo "train: the checkpoint counts $saved grasps, want 1..59" >&2; exit 1; }
head -n "$saved" "$run_dir/grasps.jsonl" > "$(dirname "$run_dir")/saved.jsonl"
"$ROOT/symgrasp" --threads 2 train --resume "$run_dir" --no-progress > /dev/null 2>&1
head -n "$saved" "$run_dir/grasps.jsonl" | cmp -s - "$(dirname "$run_dir")/saved.jsonl" \
  || { echo "train --resume: the $saved checkpointed grasp lines changed" >&2; exit 1; }
# Every grasp once and in order, every evaluation point once.
[ "$(grep -o '^{"grasp":[0-9]*' "$run_dir/grasps.jsonl" | cut -d: -f2 | tr '\n' ' ')" = "$(seq -s ' ' 0 59) " ] \
  || { echo "train --resume: grasp numbers are not 0..59 once each" >&2; exit 1; }
[ "$(grep -o '^{"grasps":[0-9]*' "$run_dir/metrics.jsonl" | cut -d: -f2 | tr '\n' ' ')" = "0 30 60 " ] \
  || { echo "train --resume: metric points are not at 0, 30, 60 grasps: $(cat "$run_dir/metrics.jsonl")" >&2; exit 1; }
test -s "$run_dir/curve.png" || { echo "train: no curve.png" >&2; exit 1; }
"$ROOT/symgrasp" eval --run "$run_dir" --grasps 5 --json | grep -q '"success_rate"' || { echo "eval: no success_rate" >&2; exit 1; }
"$ROOT/symgrasp" eval --run "$run_dir" --grasps 5 --ensemble --json | grep -q '"success_rate"' || { echo "eval --ensemble: no success_rate" >&2; exit 1; }
"$ROOT/symgrasp" eval --run "$run_dir" --grasps 5 --half-angles --json | grep -q '"success_rate"' || { echo "eval --half-angles: no success_rate" >&2; exit 1; }
if "$ROOT/symgrasp" eval --run "$run_dir" --grasps 5 --half-angles --adapt-steps 1 > /dev/null 2> "$(dirname "$run_dir")/adapt.err"; then
  echo "eval: accepted --half-angles with --adapt-steps" >&2; exit 1
fi
grep -q 'adapt-steps needs' "$(dirname "$run_dir")/adapt.err" || { echo "eval --half-angles --adapt-steps: unclear error: $(cat "$(dirname "$run_dir")/adapt.err")" >&2; exit 1; }
echo "symgrasp train (kill -9 + --resume) / eval: ok"
# The auxiliary outcome heads and extra q2 steps, end to end: they train (a non-zero
# auxiliary loss is logged) and the run evaluates.
aux_dir="$(dirname "$run_dir")/aux"
"$ROOT/symgrasp" --threads 2 train --grasps 12 --eval-every 12 --eval-grasps 3 --seed 3 \
  --learner-config "$ROOT/scripts/testdata/tiny-aux-learner.toml" --out "$aux_dir" --no-progress > /dev/null 2>&1
grep -Eq '"aux":(0\.0*[1-9]|[1-9])' "$aux_dir/grasps.jsonl" \
  || { echo "train with aux_outcome_weight: no auxiliary loss logged" >&2; exit 1; }
"$ROOT/symgrasp" eval --run "$aux_dir" --grasps 3 --json | grep -q '"success_rate"' || { echo "eval (aux run): no success_rate" >&2; exit 1; }
echo "symgrasp train with the auxiliary heads and q2 steps: ok"
# Every eval is recorded with its run; summary averages runs and pairs groups by seed.
[ "$(grep -c . "$run_dir/evaluations.jsonl")" = 3 ] || { echo "eval: want 3 lines in evaluations.jsonl" >&2; exit 1; }
"$ROOT/symgrasp" summary "$run_dir" --json | grep -q '"5 test grasps @60 (seed 1000), ensemble true"' \
  || { echo "summary: the recorded evaluation is missing" >&2; exit 1; }
"$ROOT/symgrasp" summary base: "$run_dir" aux: "$aux_dir" --curve "$(dirname "$run_dir")/summary.png" > "$(dirname "$run_dir")/summary.md"
grep -q 'aux − base, paired' "$(dirname "$run_dir")/summary.md" && test -s "$(dirname "$run_dir")/summary.png" \
  || { echo "summary: no paired column or no curve" >&2; exit 1; }
if "$ROOT/symgrasp" summary "$run_dir/checkpoint" > /dev/null 2> "$(dirname "$run_dir")/summary.err"; then
  echo "summary: accepted a folder that is not a run" >&2; exit 1
fi
grep -q 'no config.toml' "$(dirname "$run_dir")/summary.err" || { echo "summary: unclear error: $(cat "$(dirname "$run_dir")/summary.err")" >&2; exit 1; }
echo "symgrasp eval records / summary: ok"
# bench train times the grasps at a point of the learner's schedules (--at-grasp).
bench_cfg="$(dirname "$run_dir")/bench-learner.toml"
{ cat "$ROOT/scripts/testdata/tiny-learner.toml"; echo 'boltzmann_pixels_schedule = [{ from = 150, pixels = 1 }]'; } > "$bench_cfg"
for at in 0:2 150:1; do
  bench_out="$("$ROOT/symgrasp" --threads 2 bench train --learner-config "$bench_cfg" --grasps 2 --warmup 1 --at-grasp "${at%%:*}" --json)"
  grep -q "\"at_grasp\":${at%%:*}," <<<"$bench_out" && grep -q "\"l1_pixels\":${at##*:}," <<<"$bench_out" && grep -q '"sgd_ms"' <<<"$bench_out" \
    || { echo "symgrasp bench train --at-grasp ${at%%:*}: want l1_pixels ${at##*:} in $bench_out" >&2; exit 1; }
done
echo "symgrasp bench train --at-grasp: ok"
# one closing summary over all test binaries (cargo's own last line is the doc-test binary's)
awk '/^test result:/ { p += $4; f += $6; s += $8 } END { printf "tests: %d passed, %d failed, %d ignored (helpers other tests run)\n", p, f, s }' "$log"
