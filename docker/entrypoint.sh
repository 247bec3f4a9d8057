#!/usr/bin/env bash
# Source ROS 2, the built workspace and the venv, then run the command.
set -e
# shellcheck disable=SC1091
. /ws/env.sh
# shellcheck disable=SC1091
. /ws/install/setup.bash
exec "$@"
