#!/usr/bin/env bash
# Installs the `ffmpeg` and `ffprobe` programs that video and live inputs are decoded with
# (Debian's ffmpeg package, 5.1 or later for `-fps_mode`). Idempotent: a working ffmpeg on PATH
# is kept. Needs root or sudo for apt-get.
set -euo pipefail

works() {
  command -v ffmpeg >/dev/null && command -v ffprobe >/dev/null &&
    ffmpeg -nostdin -hide_banner -loglevel error -f lavfi -i testsrc=size=16x16:duration=0.1 \
      -fps_mode passthrough -f null - 2>/dev/null
}

if works; then
  exit 0
fi
if [[ $(id -u) -eq 0 ]]; then
  sudo=()
elif command -v sudo >/dev/null; then
  sudo=(sudo)
else
  echo "setup-ffmpeg: ffmpeg (5.1 or later) is missing; install it as root:" \
    "apt-get install -y --no-install-recommends ffmpeg" >&2
  exit 1
fi
echo "setup-ffmpeg: installing Debian's ffmpeg package" >&2
"${sudo[@]}" apt-get update -qq
DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends ffmpeg
if ! works; then
  echo "setup-ffmpeg: the installed ffmpeg lacks -fps_mode (needs 5.1 or later):" \
    "$(ffmpeg -version | head -1)" >&2
  exit 1
fi
