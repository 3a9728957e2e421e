#!/usr/bin/env bash
# Puts an ONNX Runtime shared library the Rust runtime loads under .cache/ and prints its path.
# It comes from a PyPI wheel (pinned version and sha256): no build step downloads anything else.
#
#   scripts/fetch-onnxruntime.sh            the default CPU library (onnxruntime 1.31.1)
#   scripts/fetch-onnxruntime.sh openvino   the library with the OpenVINO execution provider
#                                           (onnxruntime-openvino 1.24.1, OpenVINO 2025.4), for
#                                           model directories exported with --openvino; the
#                                           whole wheel is unpacked, so the folder is also an
#                                           importable `onnxruntime` for Python (PYTHONPATH)
set -euo pipefail
cd "$(dirname "$0")/.."

case "${1:-cpu}" in
  cpu)
    PACKAGE=onnxruntime
    VERSION=1.31.1
    SHA256=5752bd508126ae7c49894d3b9d2e83f0c3d487319246d04c444b393308d7ad7f
    DEST=.cache/onnxruntime
    # The one library and its licence and notices (shipped beside it by `make dist`); the
    # wheel's Python bindings are not needed.
    PATTERN="^onnxruntime/(capi/libonnxruntime\.so\.$VERSION|LICENSE|ThirdPartyNotices\.txt)$"
    REQUIRED="$DEST/LICENSE $DEST/ThirdPartyNotices.txt"
    ;;
  openvino)
    PACKAGE=onnxruntime-openvino
    VERSION=1.24.1
    SHA256=3007c803634cc69c6d52af1dea7ce729d9bb62b9a11070fd2f959119199007a8
    DEST=.cache/onnxruntime-openvino
    # The runtime finds the provider bridge and OpenVINO's libraries next to itself; the GPU and
    # NPU plugins are not needed.
    PATTERN='.'
    EXCLUDE='openvino_intel_(gpu|npu)_plugin'
    SUBDIR=onnxruntime/capi/
    ;;
  *)
    echo "usage: $0 [cpu|openvino]" >&2
    exit 2
    ;;
esac
LIB=$DEST/${SUBDIR:-}libonnxruntime.so.$VERSION

complete=1
for f in $LIB ${REQUIRED:-}; do
  [[ -f $f ]] || complete=0
done
if (( complete )); then
  echo "$LIB"
  exit 0
fi
mkdir -p "$DEST/wheel"
python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.11 \
  --platform manylinux_2_28_x86_64 --dest "$DEST/wheel" "$PACKAGE==$VERSION"
whl=$(ls "$DEST"/wheel/"${PACKAGE//-/_}"-"$VERSION"-*.whl | head -n1)
echo "$SHA256  $whl" | sha256sum --check --quiet - || {
  echo "error: $whl does not have the pinned sha256 $SHA256" >&2
  exit 1
}
python3 - "$whl" "$DEST" "$PATTERN" "${EXCLUDE:-^$}" "$LIB" "${SUBDIR+keep}" <<'PY'
import os, re, shutil, sys, zipfile
whl, dest, pattern, exclude, lib, keep = sys.argv[1:]
with zipfile.ZipFile(whl) as z:
    names = [n for n in z.namelist() if re.search(pattern, n) and not re.search(exclude, n)]
    names = [n for n in names if not n.endswith("/")]
    # The library itself last: its presence marks a complete extraction.
    names.sort(key=lambda n: n.endswith(os.path.basename(lib)))
    for name in names:
        # Paths kept (the unpacked wheel) or flattened (the one library).
        out = os.path.join(dest, name if keep else os.path.basename(name))
        os.makedirs(os.path.dirname(out), exist_ok=True)
        with z.open(name) as src, open(out + ".tmp", "wb") as f:
            shutil.copyfileobj(src, f)
        shutil.move(out + ".tmp", out)
PY
rm -rf "$DEST/wheel"
echo "$LIB"
