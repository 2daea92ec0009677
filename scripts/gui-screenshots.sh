#!/usr/bin/env bash
# Screenshots of the desktop workbench in a real window under Xvfb, each panel in use, into
# docs/screenshots/: the window's own tour (kisgmm gui --tour) records and marks a demo,
# replays it, fits and plays a skill, trains a small run, plays it in a moved scene B and
# runs table 1's smoke profile. About three minutes with a release build.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
if ! command -v xvfb-run >/dev/null; then
  echo "installing Xvfb (Debian's xvfb, xauth)" >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q xvfb xauth libxkbcommon-x11-0 libxcursor1 libxrandr2 libxi6 libgl1-mesa-dri >&2
fi
./dev setup
cargo build --release -p kisgmm-app --bin kisgmm
ws=$(mktemp -d)
trap 'rm -rf "$ws"' EXIT
out="${1:-docs/screenshots}"
mkdir -p "$out"
# Mesa's llvmpipe draws the window on the CPU.
LIBGL_ALWAYS_SOFTWARE=1 xvfb-run -a -s "-screen 0 1600x1000x24" \
  ./target/release/kisgmm gui --workspace "$ws" --tour "$out"
ls -l "$out"
