#!/usr/bin/env bash
# Make sure the book's browser test has Debian's Chromium before the test suite starts.
# Present: nothing to do. Missing: install it from Debian (apt-get) when running as root or with
# passwordless sudo; otherwise fail at once with the one command to run. Nothing downloads a
# browser build of its own (no `playwright install`).
set -euo pipefail
CHROMIUM="${ENRS_CHROMIUM:-/usr/bin/chromium}"
[ -x "${CHROMIUM}" ] && exit 0
cmd="apt-get install -y --no-install-recommends chromium fonts-dejavu-core"
if [ "${CHROMIUM}" != /usr/bin/chromium ]; then
  echo "error: ENRS_CHROMIUM=${CHROMIUM} is not an executable file" >&2
  exit 1
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "error: the book's browser test needs Chromium at /usr/bin/chromium (or ENRS_CHROMIUM=/path/to/chromium); no apt-get here to install it" >&2
  exit 1
fi
if [ "$(id -u)" = 0 ]; then
  SUDO=()
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
  SUDO=(sudo -n)
else
  echo "error: the book's browser test needs Debian's chromium; run: sudo ${cmd}" >&2
  exit 1
fi
echo "Installing Debian's chromium for the browser test (${cmd})"
export DEBIAN_FRONTEND=noninteractive
"${SUDO[@]}" apt-get update -qq
# shellcheck disable=SC2086
"${SUDO[@]}" ${cmd} -qq >/dev/null
[ -x /usr/bin/chromium ] || { echo "error: /usr/bin/chromium still missing after: ${cmd}" >&2; exit 1; }
