#!/usr/bin/env bash
# Regenerates the committed Python gRPC stubs (src/adaspace/_proto) from proto/.
#
#   scripts/regen_proto.sh           rewrite the stubs in place
#   scripts/regen_proto.sh --check   regenerate into a temp dir and diff; exit 1 on drift
#
# Uses $PYTHON (default: clients/python/.venv/bin/python, else python3), which must have
# the grpcio-tools version pinned in requirements-dev.txt: the output depends on the
# protoc bundled with grpcio-tools, so another version would report spurious drift.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
repo="$(cd "$here/../.." && pwd)"
dest="$here/src/adaspace/_proto"
generated=(action_space_pb2.py action_space_pb2.pyi action_space_pb2_grpc.py)

mode=write
case "${1:-}" in
  "") ;;
  --check) mode=check ;;
  *) echo "usage: $0 [--check]" >&2; exit 2 ;;
esac

if [[ -z "${PYTHON:-}" ]]; then
  if [[ -x "$here/.venv/bin/python" ]]; then PYTHON="$here/.venv/bin/python"; else PYTHON=python3; fi
fi

pinned="$(sed -n 's/^grpcio-tools==\([^ ]*\).*/\1/p' "$here/requirements-dev.txt")"
have="$("$PYTHON" -c 'import importlib.metadata as m; print(m.version("grpcio-tools"))' 2>/dev/null || true)"
if [[ -z "$have" ]]; then
  echo "regen_proto: grpcio-tools is not installed for $PYTHON (pip install -r $here/requirements-dev.txt)" >&2
  exit 2
fi
if [[ "$have" != "$pinned" ]]; then
  echo "regen_proto: grpcio-tools $have found, requirements-dev.txt pins $pinned" >&2
  exit 2
fi

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

"$PYTHON" -m grpc_tools.protoc \
  -I "$repo/proto" \
  --python_out="$tmp" --pyi_out="$tmp" --grpc_python_out="$tmp" \
  adaspace/v1/action_space.proto

mkdir "$tmp/out"
for f in "${generated[@]}"; do mv "$tmp/adaspace/v1/$f" "$tmp/out/$f"; done
# protoc writes imports for a top-level `adaspace.v1` package, which would collide with
# this distribution's own `adaspace` package; the stubs live flat in adaspace._proto.
# The module-name string also sets the messages' __module__ (pickling looks it up).
sed -i \
  -e 's/^from adaspace\.v1 import action_space_pb2 as /from . import action_space_pb2 as /' \
  "$tmp/out/action_space_pb2_grpc.py"
sed -i \
  -e "s/'adaspace\.v1\.action_space_pb2'/'adaspace._proto.action_space_pb2'/" \
  "$tmp/out/action_space_pb2.py"

if grep -n 'adaspace\.v1 import\|import adaspace\.v1' "$tmp/out/"*; then
  echo "regen_proto: an unrewritten adaspace.v1 import is left (see above)" >&2
  exit 1
fi

if [[ "$mode" == check ]]; then
  status=0
  for f in "${generated[@]}"; do
    if ! diff -u "$dest/$f" "$tmp/out/$f"; then status=1; fi
  done
  if [[ $status -ne 0 ]]; then
    echo "regen_proto: committed stubs differ from proto/ (run clients/python/scripts/regen_proto.sh)" >&2
  else
    echo "regen_proto: stubs match proto/ (grpcio-tools $have)"
  fi
  exit $status
fi

mkdir -p "$dest"
for f in "${generated[@]}"; do cp "$tmp/out/$f" "$dest/$f"; done
echo "regen_proto: wrote ${generated[*]} to $dest (grpcio-tools $have)"
