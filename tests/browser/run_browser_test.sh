#!/usr/bin/env bash
# Browser test of the SeasonStepper: serve JupyterLab on 127.0.0.1, open 02_step_through_a_season.ipynb in
# headless Chromium (Debian's /usr/bin/chromium, driven by playwright-core), run all cells, click Step and
# check the new day and the Q heatmap; a screenshot goes to build/browser/stepper.png. Then notebook 01: run
# all, click "Best schedule for these weights" and wait for its timeline (build/browser/best_schedule.png).
# Starts and stops its own server, is bounded in time, exits non-zero on failure.
# Needs: apt-get install chromium; (cd tests/browser && npm install) — PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD is set.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
VENV="${VENV:-$ROOT/.venv}"
TIMEOUT_S="${BROWSER_TEST_TIMEOUT_S:-300}"
SCREENSHOT="${SCREENSHOT:-$ROOT/build/browser/stepper.png}"
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1
if [[ -z "${LMAG_DSSAT_DATA:-}" && -d "$ROOT/../shared/dssat" ]]; then
  export LMAG_DSSAT_DATA="$(cd "$ROOT/../shared/dssat" && pwd)"
fi

command -v "${CHROMIUM:-/usr/bin/chromium}" >/dev/null || { echo "chromium missing: apt-get install -y chromium" >&2; exit 2; }
if [[ ! -d "$HERE/node_modules/playwright-core" ]]; then
  (cd "$HERE" && npm install --no-audit --no-fund --silent)
fi

# A scratch copy of the notebook, so the checkout's notebook never gets outputs saved into it.
WORK="$(mktemp -d -t lmag-browser-XXXXXX)"
cp "$ROOT/notebooks/02_step_through_a_season.ipynb" "$WORK/"
# Notebook 01 with small settings appended to its parameters cell (as papermill would): the baselines only and
# a 10 s search, so the best-schedule click answers in seconds.
"$VENV/bin/python" - "$ROOT/notebooks/01_reward_weights.ipynb" "$WORK/01_reward_weights.ipynb" <<'PY'
import sys, nbformat
nb = nbformat.read(sys.argv[1], as_version=4)
params = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
params.source += '\ntrained = False\npolicies = ["florida-guideline", "null"]\nbest_schedule_s = 10.0'
nbformat.write(nb, sys.argv[2])
PY
mkdir -p "$WORK/settings/@jupyterlab/apputils-extension" "$WORK/settings/@jupyterlab/notebook-extension" \
  "$WORK/workspaces" "$WORK/runtime" "$WORK/config"
echo '{"fetchNews": "false"}' >"$WORK/settings/@jupyterlab/apputils-extension/notification.jupyterlab-settings"
# JupyterLab 4 virtualises a long notebook: an output scrolled out of view is not laid out, so plotly cannot
# draw the heatmap there (the first-run failure: the figure was attached but never drawn). Render every cell.
echo '{"windowingMode": "none"}' >"$WORK/settings/@jupyterlab/notebook-extension/tracker.jupyterlab-settings"
PORT="$("$VENV/bin/python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
SERVER_LOG="$WORK/jupyter.log"
TOKEN="$("$VENV/bin/python" -c 'import secrets; print(secrets.token_hex(16))')"  # authenticated, as make lab

cleanup() {
  if [[ -n "${SERVER_PID:-}" ]] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill "$SERVER_PID" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$SERVER_PID" 2>/dev/null || break; sleep 0.1; done
    kill -9 "$SERVER_PID" 2>/dev/null || true
  fi
  rm -rf "$WORK"
}
trap cleanup EXIT

ROOT_FLAG=()
[[ "$(id -u)" == 0 ]] && ROOT_FLAG=(--allow-root)  # containers often run as root

start=$(date +%s)
JUPYTER_CONFIG_DIR="$WORK/config" JUPYTER_RUNTIME_DIR="$WORK/runtime" \
JUPYTERLAB_SETTINGS_DIR="$WORK/settings" JUPYTERLAB_WORKSPACES_DIR="$WORK/workspaces" \
  "$VENV/bin/jupyter" lab --no-browser --ip=127.0.0.1 --port="$PORT" --IdentityProvider.token="$TOKEN" \
  --ServerApp.root_dir="$WORK" --ServerApp.open_browser=False \
  --LabApp.expose_app_in_browser=True \
  --LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate \
  --LabApp.news_url=None "${ROOT_FLAG[@]}" >"$SERVER_LOG" 2>&1 &
SERVER_PID=$!

for _ in $(seq 120); do
  if curl -fsS "http://127.0.0.1:$PORT/api/status?token=$TOKEN" >/dev/null 2>&1; then break; fi
  kill -0 "$SERVER_PID" 2>/dev/null || { echo "jupyter lab exited:" >&2; cat "$SERVER_LOG" >&2; exit 1; }
  sleep 0.5
done
curl -fsS "http://127.0.0.1:$PORT/api/status?token=$TOKEN" >/dev/null || { echo "jupyter lab did not start" >&2; cat "$SERVER_LOG" >&2; exit 1; }
echo "[browser] JupyterLab up on port $PORT after $(( $(date +%s) - start )) s"

status=0
timeout "$TIMEOUT_S" node "$HERE/stepper.test.js" "http://127.0.0.1:$PORT" "$SCREENSHOT" "$TOKEN" || status=$?
if [[ $status -eq 0 ]]; then  # the best-schedule action of notebook 01: click, wait for the timeline
  timeout "$TIMEOUT_S" node "$HERE/best_schedule.test.js" "http://127.0.0.1:$PORT" \
    "$(dirname "$SCREENSHOT")/best_schedule.png" "$TOKEN" || status=$?
fi
if [[ $status -ne 0 ]]; then
  echo "[browser] FAILED (status $status); server log tail:" >&2
  tail -n 30 "$SERVER_LOG" >&2
fi
echo "[browser] total $(( $(date +%s) - start )) s"
exit $status
