#!/usr/bin/env bash
# Screenshot of the rerun viewer showing a `membank view` recording: the viewer binary that ships in
# rerun-sdk, in a virtual X display, rendering on the CPU (Mesa's Vulkan llvmpipe driver).
#   needs (Debian): apt-get install -y xvfb xauth mesa-vulkan-drivers
#   usage: docs/viewer_screenshot.sh FILE.rrd [OUT.png]
set -euo pipefail
RRD=${1:?usage: docs/viewer_screenshot.sh FILE.rrd [OUT.png]}
OUT=${2:-docs/rerun-viewer.png}
HERE=$(cd "$(dirname "$0")/.." && pwd)
RERUN=${RERUN:-$HERE/.venv/bin/rerun}
PY=${PY:-$HERE/.venv/bin/python}
RAW=$(mktemp --suffix=.png)
"$RERUN" analytics disable >/dev/null 2>&1 || true
# The viewer renders at 2 px per point: 1400x875 points give a 2800x1750 picture, halved below.
# The X pointer starts at the screen centre: a screen much larger than the window keeps it (and its
# hover tooltips) off the views.
xvfb-run -a -s "-screen 0 3200x2000x24" "$RERUN" --screenshot-to "$RAW" --window-size 1400x875 "$RRD"
"$PY" -c "import sys; from PIL import Image; im = Image.open(sys.argv[1]); im.resize((im.width // 2, im.height // 2), Image.LANCZOS).save(sys.argv[2], optimize=True)" "$RAW" "$OUT"
rm -f "$RAW"
echo "wrote $OUT"
