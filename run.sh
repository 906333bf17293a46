#!/usr/bin/env bash
# flexarm_ros entry point. Sets up .venv when needed (scripts/ensure_venv.sh), then:
#   ./run.sh demo [ARGS]         the main job: `flexarm demo ARGS` (see `./run.sh demo --help`)
#   ./run.sh test [PYTEST ARGS]  the test suite (default: the whole test/ tree); exit code = pytest's
#   ./run.sh flexarm [ARGS]      any other `flexarm` command, e.g. `./run.sh flexarm model poles`
# ROS 2 runs from the PyPI wheels in .venv: AMENT_PREFIX_PATH is set to the venv (ament index look-ups),
# and DDS discovery is limited to this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; for `demo`
# and `flexarm` only when not already set).
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
venv=${FLEXARM_VENV:-$repo/.venv}
export FLEXARM_VENV=$venv

usage() {
  sed -n '2,8p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
}

command=${1:-}
if [[ -z $command ]]; then
  usage >&2
  exit 2
fi
shift

case $command in
  demo | flexarm)
    "$repo/scripts/ensure_venv.sh"
    export AMENT_PREFIX_PATH=$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}
    export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
    export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
    if [[ $command == demo ]]; then
      set -- demo "$@"
    fi
    exec "$venv/bin/python" -m flexarm_ros.cli.main "$@"
    ;;
  test)
    "$repo/scripts/ensure_venv.sh"
    # The FEA tests run CalculiX (ccx); installed from Debian's packages when missing (root only;
    # elsewhere those tests are skipped with the reason).
    "$repo/scripts/install_calculix.sh" || echo "run.sh: CalculiX unavailable; FEA tests will be skipped." >&2
    cd "$repo"
    # Isolation of the test run: only the venv's ROS packages, DDS on this machine only, a domain of
    # its own (test/conftest.py draws another one unless FLEXARM_TEST_DOMAIN_FIXED is set), no GUI.
    export AMENT_PREFIX_PATH=$venv
    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    if [[ -z ${FLEXARM_TEST_DOMAIN_FIXED:-} ]]; then
      export ROS_DOMAIN_ID=$((RANDOM % 100 + 1))
    fi
    export MPLBACKEND=Agg
    # One BLAS thread per process: on this 2-core machine every node is its own process, and
    # multithreaded OpenBLAS makes the small dense products 2-4x slower under contention.
    export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
    export PYTHONDONTWRITEBYTECODE=1
    unset PYTHONPATH  # a sourced /opt/ros setup would mix another rclpy into the venv's
    if [[ $# -eq 0 ]]; then
      set -- test
    fi
    rc=0
    "$venv/bin/python" -m pytest -q -p no:cacheprovider --timeout=300 "$@" || rc=$?
    if ((rc == 5)); then
      echo "ERROR: pytest collected no tests (exit code 5)." >&2
    fi
    exit "$rc"
    ;;
  -h | --help | help)
    usage
    ;;
  *)
    echo "ERROR: unknown command '$command'." >&2
    usage >&2
    exit 2
    ;;
esac
