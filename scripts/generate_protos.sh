#!/usr/bin/env bash
# Generate the Python protobuf/gRPC code (and mypy stubs) for proto/guardad/v1/*.proto.
#
#   scripts/generate_protos.sh [OUT_DIR]     (default: services/proto_gen; PYTHON selects the interpreter)
#
# The generated modules live in the package services.proto_gen.guardad.v1; protoc writes absolute imports
# (`from guardad.v1 import types_pb2`), which are rewritten to that package path. The output is committed, and
# tests/proto/test_generated_up_to_date.py checks that it matches what this script produces.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PYTHON="${PYTHON:-$ROOT/.venv/bin/python}"
OUT="${1:-$ROOT/services/proto_gen}"
PKG="services.proto_gen"

# Absolute paths, so that relative arguments mean the same before and after the cd below.
PYTHON="$("$PYTHON" -c 'import sys; print(sys.executable)')"
BIN="$(dirname "$PYTHON")"
mkdir -p "$OUT/guardad/v1"
OUT="$(cd "$OUT" && pwd)"
rm -f "$OUT"/guardad/v1/*_pb2*.py "$OUT"/guardad/v1/*_pb2*.pyi
cd "$ROOT"
"$PYTHON" -m grpc_tools.protoc -Iproto \
    --plugin=protoc-gen-mypy="$BIN/protoc-gen-mypy" \
    --plugin=protoc-gen-mypy_grpc="$BIN/protoc-gen-mypy_grpc" \
    --python_out="$OUT" --grpc_python_out="$OUT" \
    --mypy_out="$OUT" --mypy_grpc_out="$OUT" \
    proto/guardad/v1/*.proto

for f in "$OUT"/guardad/v1/*_pb2*.py "$OUT"/guardad/v1/*_pb2*.pyi; do
    sed -i -E \
        -e "s/^from guardad\.v1 import /from $PKG.guardad.v1 import /" \
        -e "s/^import guardad\.v1\.([a-z_0-9]+)$/import $PKG.guardad.v1.\1/" \
        -e "s/([^.a-zA-Z_])guardad\.v1\.([a-z_0-9]+_pb2)\./\1$PKG.guardad.v1.\2./g" \
        "$f"
done
for d in "$OUT" "$OUT/guardad" "$OUT/guardad/v1"; do
    [ -f "$d/__init__.py" ] || printf '"""Generated protobuf code (scripts/generate_protos.sh); do not edit."""\n' >"$d/__init__.py"
done
