#!/usr/bin/env bash
# Runs one contract check with Node.js; exit 77 (ctest: skipped) with the reason when the tools are absent.
cd "$(dirname "$0")"
if ! command -v node > /dev/null; then
  echo "SKIP: node not found (scripts/install-deps.sh --with-test-tools installs it)"
  exit 77
fi
if [ ! -d node_modules/@apidevtools ]; then
  echo "SKIP: tests/contract/node_modules missing (scripts/install-deps.sh --with-test-tools runs npm ci)"
  exit 77
fi
exec node "$@"
