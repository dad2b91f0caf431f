#!/usr/bin/env bash
# Mutation testing of the core modules (pyproject's [tool.mutmut] only_mutate) with mutmut 3:
# every mutant is run against the tests that reach its function; `mutmut results` lists the
# survivors, `mutmut show NAME` one of them. docs/TESTING.md has the last run's summary.
# akfs_log/samples is a symlink, which mutmut's copy does not follow: it is made inside mutants/
# first (akfs_log/converters, the other, is a source path of its own in pyproject).
set -euo pipefail
cd "$(dirname "$0")/.."
rm -rf mutants
mkdir -p mutants/akfs_log
ln -s ../samples mutants/akfs_log/samples
exec mutmut run "$@"
