#!/usr/bin/env bash
# Generate the Python protobuf/gRPC code (and mypy stubs) from proto/, in two places:
#
#   services/proto_gen                  every service's API (proto/guardad/v1/*.proto), package services.proto_gen
#   clients/python/guardad_client/_proto  what the slim client needs (the gateway's API and the google.rpc
#                                         mirror proto/guardad/client/v1/), package guardad_client._proto
#
#   scripts/generate_protos.sh [OUT_ROOT]   (default: the repository root; PYTHON selects the interpreter)
#
# OUT_ROOT stands for the repository root: the two trees above are written under it. protoc writes absolute
# imports (`from guardad.v1 import types_pb2`), which are rewritten to each tree's package path. The output is
# committed, and tests/proto/test_generated_up_to_date.py checks that both trees match what this script produces.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PYTHON="${PYTHON:-$ROOT/.venv/bin/python}"
OUT_ROOT="${1:-$ROOT}"

# Absolute paths, so that relative arguments mean the same before and after the cd below.
PYTHON="$("$PYTHON" -c 'import sys; print(sys.executable)')"
BIN="$(dirname "$PYTHON")"
mkdir -p "$OUT_ROOT"
OUT_ROOT="$(cd "$OUT_ROOT" && pwd)"
cd "$ROOT"

# generate OUT PKG PROTO...: the proto files (paths under proto/) into OUT, as the package PKG.
generate() {
    local out="$1" pkg="$2" dir f
    shift 2
    local dirs=() protos=()
    for f in "$@"; do
        protos+=("proto/$f")
        dir="$(dirname "$f")"
        [[ " ${dirs[*]} " == *" $dir "* ]] || dirs+=("$dir")
    done
    for dir in "${dirs[@]}"; do
        mkdir -p "$out/$dir"
        rm -f "$out/$dir"/*_pb2*.py "$out/$dir"/*_pb2*.pyi
    done
    "$PYTHON" -m grpc_tools.protoc -Iproto \
        --plugin=protoc-gen-mypy="$BIN/protoc-gen-mypy" \
        --plugin=protoc-gen-mypy_grpc="$BIN/protoc-gen-mypy_grpc" \
        --python_out="$out" --grpc_python_out="$out" \
        --mypy_out="$out" --mypy_grpc_out="$out" \
        "${protos[@]}"
    for dir in "${dirs[@]}"; do
        for f in "$out/$dir"/*_pb2*.py "$out/$dir"/*_pb2*.pyi; do
            sed -i -E \
                -e "s/^from (guardad\.([a-z_0-9]+\.)?v1) import /from $pkg.\1 import /" \
                -e "s/^import (guardad\.([a-z_0-9]+\.)?v1\.[a-z_0-9]+)$/import $pkg.\1/" \
                -e "s/([^.a-zA-Z_])(guardad\.([a-z_0-9]+\.)?v1\.[a-z_0-9]+_pb2)\./\1$pkg.\2./g" \
                "$f"
        done
        # Every directory from OUT down to the protos is a package.
        local d="$out/$dir"
        while :; do
            [ -f "$d/__init__.py" ] || printf '"""Generated protobuf code (scripts/generate_protos.sh); do not edit."""\n' >"$d/__init__.py"
            [ "$d" = "$out" ] && break
            d="$(dirname "$d")"
        done
    done
}

cd proto
SERVICES=(guardad/v1/*.proto)
cd "$ROOT"
generate "$OUT_ROOT/services/proto_gen" services.proto_gen "${SERVICES[@]}"
# The client ships its own copy of the gateway's messages (it must import nothing of services), and only what
# it needs: the public API, and the google.rpc mirror it decodes error details with. Both copies register the
# same files in protobuf's default pool, which accepts a file added again unchanged, so one process may load both.
generate "$OUT_ROOT/clients/python/guardad_client/_proto" guardad_client._proto \
    guardad/v1/types.proto guardad/v1/gateway.proto guardad/client/v1/rpc_status.proto
