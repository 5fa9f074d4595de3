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
cargo test --release --workspace "$@"
# the command contract other checks rely on
"$ROOT/symgrasp" equi check --json > /dev/null
echo "symgrasp equi check: ok"
