#!/bin/sh
# SPDX-License-Identifier: MIT
# Sums the closing lines ("suite: N passed, N failed") of every log given, and prints the
# one line make check ends with. A log without its closing line (a crash) counts as a failure.
set -u
pass=0 fail=0
for log in "$@"; do
  line=$(grep -E '^[a-z0-9-]+: [0-9]+ passed, [0-9]+ failed$' "$log" | tail -n 1)
  if [ -z "$line" ]; then
    echo "$(basename "$log" .log): no closing line (crashed or did not run); see $log"
    fail=$((fail + 1))
    continue
  fi
  p=$(echo "$line" | sed -E 's/.*: ([0-9]+) passed.*/\1/')
  f=$(echo "$line" | sed -E 's/.* ([0-9]+) failed$/\1/')
  echo "  $line"
  pass=$((pass + p)); fail=$((fail + f))
done
echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
