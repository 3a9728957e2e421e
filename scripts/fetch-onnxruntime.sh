#!/usr/bin/env bash
# Puts the ONNX Runtime shared library the Rust runtime loads at .cache/onnxruntime/.
# It comes from the PyPI wheel (pinned version and sha256): no build step downloads anything else.
set -euo pipefail
cd "$(dirname "$0")/.."

VERSION=1.31.1
SHA256=5752bd508126ae7c49894d3b9d2e83f0c3d487319246d04c444b393308d7ad7f
DEST=.cache/onnxruntime
LIB=$DEST/libonnxruntime.so.$VERSION

if [[ -f $LIB ]]; then
  echo "$LIB"
  exit 0
fi
mkdir -p "$DEST/wheel"
python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.11 \
  --platform manylinux_2_28_x86_64 --dest "$DEST/wheel" "onnxruntime==$VERSION"
whl=$(ls "$DEST"/wheel/onnxruntime-"$VERSION"-*.whl | head -n1)
echo "$SHA256  $whl" | sha256sum --check --quiet - || {
  echo "error: $whl does not have the pinned sha256 $SHA256" >&2
  exit 1
}
python3 - "$whl" "$LIB" <<'PY'
import shutil, sys, zipfile
whl, dest = sys.argv[1], sys.argv[2]
name = "onnxruntime/capi/" + dest.rsplit("/", 1)[1]
with zipfile.ZipFile(whl) as z, z.open(name) as src, open(dest + ".tmp", "wb") as out:
    shutil.copyfileobj(src, out)
shutil.move(dest + ".tmp", dest)
PY
rm -rf "$DEST/wheel"
echo "$LIB"
