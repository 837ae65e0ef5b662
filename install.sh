#!/usr/bin/env bash
# Install curator for development in one command: the package with its test tools (extras: dev, or
# e.g. `bash install.sh dev,ray`), and Label Studio in a virtual environment of its own
# (.venv-label-studio: its Django pins clash with curator's) for the tests that run a real server.
# The two installs run side by side (Label Studio's takes about 2 minutes, then a minute migrating
# the empty database its test servers copy, so each starts in seconds instead of 45 s).
#
# `--only package` or `--only label-studio` installs one of the two (.ci/run starts the tests while
# Label Studio's install goes on in the background).
set -euo pipefail
cd "$(dirname "$0")"
extras=dev
only=both
while (($#)); do
  case "$1" in
    --only) only="${2:?--only needs package or label-studio}"; shift 2 ;;
    *) extras="$1"; shift ;;
  esac
done

package() {
  python -m pip install --quiet -e ".[$extras]"
}

label_studio() {
  python -m venv .venv-label-studio &&
    .venv-label-studio/bin/python -m pip install --quiet --no-compile "label-studio==1.23.*" "sentry-sdk<3" &&
    .venv-label-studio/bin/python curator/labeling/label_studio_server.py prepare
}

case "$only" in
  package) package ;;
  label-studio) label_studio ;;
  both)
    label_studio &
    ls_install=$!
    package
    wait "$ls_install"
    ;;
  *) echo "install.sh: --only takes package or label-studio, not '$only'" >&2; exit 2 ;;
esac
