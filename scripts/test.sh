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
cargo test --release --workspace "$@" 2>&1 | tee "$log"
# the command contract other checks rely on
"$ROOT/symgrasp" equi check --json > /dev/null
echo "symgrasp equi check: ok"
# one closing summary over all test binaries (cargo's own last line is the doc-test binary's)
awk '/^test result:/ { p += $4; f += $6; s += $8 } END { printf "tests: %d passed, %d failed, %d skipped\n", p, f, s }' "$log"
