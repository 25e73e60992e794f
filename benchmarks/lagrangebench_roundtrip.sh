#!/usr/bin/env bash
# Forwards to benchmarks/validation/lagrangebench_roundtrip.sh (moved in issue 24; issues name this path), same arguments.
exec bash "$(dirname "$0")/validation/lagrangebench_roundtrip.sh" "$@"
