#!/usr/bin/env bash
# Install curator for development in one command: the package with its test tools (extras: dev, or
# e.g. `bash install.sh dev,ray`), and Label Studio in a virtual environment of its own
# (.venv-label-studio: its Django pins clash with curator's) for the tests that run a real server.
# The two installs run side by side (Label Studio's takes about 2 minutes).
set -euo pipefail
cd "$(dirname "$0")"
extras="${1:-dev}"
( python -m venv .venv-label-studio &&
  .venv-label-studio/bin/python -m pip install --quiet "label-studio==1.23.*" "sentry-sdk<3" ) &
label_studio=$!
python -m pip install --quiet -e ".[$extras]"
wait "$label_studio"
