#!/bin/sh
# SPDX-License-Identifier: MIT
# bin2c.sh FILE NAME: FILE's bytes as a C array NAME (for embedding a probe in firmware tests).
set -eu
echo "/* generated from $1 by tests/bin2c.sh */"
echo "static const unsigned char $2[] = {"
od -An -tu1 -v "$1" | sed 's/  */ /g; s/^ //; s/ $//; s/ /, /g; s/$/,/'
echo "};"
