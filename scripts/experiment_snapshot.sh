#!/bin/bash
# Run `pushcell experiment` from a frozen git worktree of one commit, so that edits made in this
# checkout while a long run goes on cannot reach its workers (they import the worktree's sources
# via PYTHONPATH, ahead of the venv's editable installs). Trial pools come from this checkout's
# cache; the output directory is resolved against this checkout.
#
#   scripts/experiment_snapshot.sh COMMIT all --jobs 2 --out results/full-run [--resume]
set -euo pipefail
if [ $# -lt 2 ]; then
    echo "usage: $0 COMMIT EXPERIMENT-ARGS..." >&2
    exit 2
fi
root=$(cd "$(dirname "$0")/.." && pwd)
commit=$(git -C "$root" rev-parse --verify "$1^{commit}")
shift
snapshot=${PUSHCELL_SNAPSHOT_DIR:-/tmp/pushcell-snapshot-${commit:0:7}}
if [ ! -e "$snapshot/.git" ]; then
    git -C "$root" worktree add --detach "$snapshot" "$commit" >&2
fi
if [ "$(git -C "$snapshot" rev-parse HEAD)" != "$commit" ]; then
    echo "$snapshot is not at $commit: remove it (git worktree remove $snapshot)" >&2
    exit 2
fi
export AMENT_PREFIX_PATH="$root/.venv"
export PUSHCELL_TRIAL_CACHE="${PUSHCELL_TRIAL_CACHE:-$root/cache/trials}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
PYTHONPATH=$(find "$snapshot/src" -mindepth 1 -maxdepth 1 -type d ! -name push_interfaces | sort | tr '\n' ':')
export PYTHONPATH
args=()
while [ $# -gt 0 ]; do
    if [ "$1" = "--out" ] && [ $# -gt 1 ]; then
        case "$2" in /*) args+=("$1" "$2") ;; *) args+=("$1" "$root/$2") ;; esac
        shift 2
    else
        args+=("$1")
        shift
    fi
done
cd "$snapshot"
exec "$root/.venv/bin/pushcell" experiment "${args[@]}"
