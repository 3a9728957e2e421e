#!/usr/bin/env bash
# Runs Debian's chromium headless, as root, with a fresh profile and nothing that reaches the
# network, passing its arguments on: e.g. `--screenshot=out.png --window-size=1024,768 URL` or
# `--dump-dom URL`. WebGL runs on SwiftShader (no GPU). Used by the viewer's browser test and
# `make docs-viewer`; `scripts/setup-chromium.sh` installs chromium.
set -euo pipefail
if ! command -v chromium >/dev/null 2>&1; then
    echo "chromium not found: run scripts/setup-chromium.sh" >&2
    exit 127
fi
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --use-angle=swiftshader --enable-unsafe-swiftshader --hide-scrollbars \
    --user-data-dir="$profile" --virtual-time-budget=15000 "$@" 2>"$profile/stderr" || {
    status=$?
    cat "$profile/stderr" >&2
    exit "$status"
}
