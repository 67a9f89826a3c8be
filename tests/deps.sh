#!/bin/sh
# SPDX-License-Identifier: MIT
# deps.sh PACKAGE...: installs the Debian packages that are missing, when run as root;
# otherwise names them and fails. Used by the Makefile before building anything. Without dpkg
# (not Debian) it checks nothing: the compiler then names what is missing.
set -u
command -v dpkg-query > /dev/null 2>&1 || exit 0 # not Debian: the build itself says what it misses
missing=""
for p in "$@"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing="$missing $p"
done
[ -z "$missing" ] && exit 0
if ! command -v apt-get >/dev/null 2>&1; then
  echo "envprobe: missing Debian packages:$missing, and this machine has no apt-get; install them by hand." >&2
  exit 1
fi
if [ "$(id -u)" != 0 ]; then
  echo "envprobe: missing Debian packages:$missing. Run as root, or: sudo apt-get install -y$missing" >&2
  exit 1
fi
echo "envprobe: installing missing Debian packages:$missing" >&2
export DEBIAN_FRONTEND=noninteractive
if ! { apt-get update -qq && apt-get install -y -qq --no-install-recommends $missing; } >&2; then
  echo "envprobe: apt-get could not install:$missing (see the messages above: no network, or an unknown package on this release?)" >&2
  exit 1
fi
