#!/usr/bin/env bash
# The whole test suite (make test). Fails when pytest collects no test at all.
set -uo pipefail
cd "$(dirname "$0")/.."
VENV=${PUSHCELL_VENV:-$PWD/.venv}
export AMENT_PREFIX_PATH=$VENV
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export PATH=$VENV/bin:$PATH
"$VENV/bin/python" -m pytest "$@"
rc=$?
if [[ $rc -eq 5 ]]; then
  echo "run_tests: pytest collected no tests: that is a failure, not a pass" >&2
  exit 1
fi
exit $rc
