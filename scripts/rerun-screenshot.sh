#!/usr/bin/env bash
# A recording open in the rerun viewer, as a picture: records a short evaluation (or takes
# the .rrd given), opens it in the viewer of the `rerun-sdk` Python package (installed once
# into the kisgmm cache) in a window under Xvfb, on lavapipe (Mesa's software Vulkan), and
# saves the viewer's own screenshot.
#   scripts/rerun-screenshot.sh [OUT.png] [FILE.rrd]
# Without FILE.rrd it fits a drawer skill on 4 scripted demos in A and records 3 trials in B
# with target/release/kisgmm (or $KISGMM_BIN).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out="${1:-docs/screenshots/rerun-eval.png}"
rrd="${2:-}"
bin="${KISGMM_BIN:-target/release/kisgmm}"
cache="${KISGMM_CACHE:-$HOME/.cache/kisgmm}"
sdk="$cache/rerun-sdk-0.36.3"   # the viewer of the SDK version the crate pins
viewer="$sdk/rerun_sdk/rerun_cli/rerun"

missing=()
for p in xvfb xauth mesa-vulkan-drivers libvulkan1 libxkbcommon-x11-0; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "installing ${missing[*]} (Debian's)" >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >&2
fi
if [ ! -x "$viewer" ]; then
  echo "installing rerun-sdk 0.36.3 into $sdk (the viewer, once)" >&2
  rm -rf "$sdk.partial"
  python3 -m pip install --disable-pip-version-check -q --target "$sdk.partial" rerun-sdk==0.36.3 >&2
  rm -rf "$sdk"
  mv "$sdk.partial" "$sdk"
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
if [ -z "$rrd" ]; then
  [ -x "$bin" ] || { echo "rerun-screenshot: no binary at $bin (cargo build --release -p kisgmm-app)" >&2; exit 1; }
  "$bin" demos record --scene A --skill drawer --count 4 --seed 0 --out "$work/demos" --no-images >&2
  "$bin" skill fit --demos "$work/demos" --components 4 --out "$work/drawer.json" >&2
  rrd="$work/eval.rrd"
  "$bin" eval --scene B --policy gmm --skill-file "$work/drawer.json" --trials 3 --rerun "$rrd" >&2
fi
mkdir -p "$(dirname "$out")"
rm -f "$out"
# The screen is twice the window: X's pointer starts at the screen's centre, outside the
# window, so no hover tooltip covers the picture.
# The viewer lays the recording out with its default blueprint, saves the picture and quits
# (rerun 0.36's viewer may panic on that way out, after the picture is written: the picture
# decides).
RERUN_ANALYTICS=false WGPU_BACKEND=vulkan XDG_RUNTIME_DIR="$work" timeout 300 xvfb-run -a -s "-screen 0 3200x2000x24" \
  "$viewer" --window-size 1500x900 --hide-welcome-screen --screenshot-to "$out" "$rrd" >"$work/viewer.log" 2>&1 || true
[ -s "$out" ] || { cat "$work/viewer.log" >&2; echo "rerun-screenshot: the viewer saved no picture" >&2; exit 1; }
# The viewer saves at twice the window's size: halved for the docs (Pillow came with the SDK).
PYTHONPATH="$sdk" python3 -c "
from PIL import Image
im = Image.open('$out').convert('RGB')
im.resize((im.width // 2, im.height // 2), Image.LANCZOS).save('$out', optimize=True)
"
echo "$out"
