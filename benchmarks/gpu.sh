#!/usr/bin/env bash
# Forwards to benchmarks/speed/gpu.sh (moved in issue 24; issues name this path), same arguments.
exec bash "$(dirname "$0")/speed/gpu.sh" "$@"
