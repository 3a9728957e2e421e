#!/usr/bin/env bash
# Creates .venv with the export pipeline's pinned environment (torch is a ~3 GB CUDA build from
# PyPI; pip's cache makes the second install fast). Idempotent: a matching .venv is kept.
set -euo pipefail
cd "$(dirname "$0")/.."

REQ=export/requirements.txt
STAMP=.venv/.requirements.sha256
want=$(sha256sum "$REQ" | cut -d' ' -f1)
if [[ -x .venv/bin/python && -f $STAMP && $(cat "$STAMP") == "$want" ]]; then
  exit 0
fi
python3 -m venv .venv
.venv/bin/pip install --quiet --upgrade pip
.venv/bin/pip install --quiet -r "$REQ"
.venv/bin/pip install --quiet --no-deps --no-build-isolation -e export
echo "$want" > "$STAMP"
