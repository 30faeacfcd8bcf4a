#!/usr/bin/env bash
# Set everything up and run the main job: `ols demo`, the embedded simulated deployment
# (one worker process per station on the simulated world, real ZeroMQ links) with the
# operator console on it. Close the window (or Ctrl+C) to stop everything.
# Without a display it runs the console offscreen for DEMO_SECONDS (default 90) and saves
# screenshots of the window and its panels into out/demo/ to look at.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
out=${OUT:-out/demo}
mkdir -p "$out"
if [ -n "${DISPLAY:-}${WAYLAND_DISPLAY:-}" ] || [ -n "${QT_QPA_PLATFORM:-}" ]; then
  exec .venv/bin/ols demo --logs "$out/logs" "$@"
fi
echo "demo: no display here: running the console offscreen for ${DEMO_SECONDS:-90} s; screenshots go to $out/"
QT_QPA_PLATFORM=offscreen SDL_VIDEODRIVER=dummy .venv/bin/ols demo --duration "${DEMO_SECONDS:-90}" \
  --screenshots "$out" --logs "$out/logs" "$@"
echo "demo: look at $out/console_window.png (and the other console_*.png); worker logs in $out/logs/"
