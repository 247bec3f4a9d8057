#!/usr/bin/env bash
# One setup for every place the workspace is built: `make setup` on a plain
# machine (ROS 2 Kilted from PyPI wheels in .venv/) and the Docker image
# (`ERA_SYSTEM_ROS=1`: ROS 2 from the base image's /opt/ros, Python packages
# for the learner from the same lock file). Idempotent: each stage keeps a
# stamp of what it was built from and is skipped when nothing changed.
#
#   scripts/setup.sh            # venv + wheels + fix-up + colcon build + env.sh
#   ERA_SYSTEM_ROS=1 scripts/setup.sh   # inside a ROS 2 install (docker/)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="${ERA_VENV:-$ROOT/.venv}"
LOCK="$ROOT/requirements.lock"
SYSTEM_ROS="${ERA_SYSTEM_ROS:-0}"
STAMPS="$ROOT/build/.era-stamps"

say() { printf 'setup: %s\n' "$*"; }
die() { printf 'setup: error: %s\n' "$*" >&2; exit 1; }

# --- prerequisites: one line each, before anything can fail obscurely -------
check_prereqs() {
  PYTHON="${ERA_PYTHON:-}"
  if [ -z "$PYTHON" ] && [ "$SYSTEM_ROS" = 1 ]; then
    # Inside a ROS 2 install: the interpreter its rclpy was built for.
    PYTHON="$(command -v python3 || true)"
  fi
  if [ -z "$PYTHON" ]; then
    for cand in python3.11 python3; do
      if command -v "$cand" >/dev/null 2>&1 &&
         "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
        PYTHON="$(command -v "$cand")"; break
      fi
    done
  fi
  [ -n "$PYTHON" ] || die "Python 3.11 not found (the ROS 2 Kilted wheels are built for CPython 3.11): install it (Debian: apt-get install python3.11 python3.11-venv python3.11-dev; or pyenv install 3.11) or set ERA_PYTHON=/path/to/python3.11"
  "$PYTHON" -c 'import venv, ensurepip' 2>/dev/null || die "Python 3.11 at $PYTHON has no venv/ensurepip module: install python3.11-venv"
  command -v cmake >/dev/null 2>&1 || die "cmake not found (needed to build era_msgs): apt-get install cmake"
  command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || die "no C compiler found (needed to build era_msgs): apt-get install build-essential"
  command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 || die "no C++ compiler found (needed to build era_msgs): apt-get install g++"
  command -v make >/dev/null 2>&1 || die "make not found: apt-get install make"
  "$PYTHON" -c 'import sysconfig, os, sys; h = os.path.join(sysconfig.get_paths()["include"], "Python.h"); sys.exit(not os.path.exists(h))' ||
    die "Python headers (Python.h) missing for $PYTHON: apt-get install python3.11-dev"
}

stamp_of() { cat "$@" 2>/dev/null | sha256sum | cut -d' ' -f1; }
stamp_ok() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
stamp_set() { mkdir -p "$STAMPS"; printf '%s\n' "$2" > "$STAMPS/$1"; }

# --- Python environment --------------------------------------------------------
make_venv() {
  if [ ! -x "$VENV/bin/python" ]; then
    say "creating $VENV"
    if [ "$SYSTEM_ROS" = 1 ]; then
      "$PYTHON" -m venv --system-site-packages "$VENV"
    else
      "$PYTHON" -m venv "$VENV"
    fi
  fi
}

install_requirements() {
  local want lockfile="$LOCK"
  if [ "$SYSTEM_ROS" = 1 ]; then
    # The base image brings rclpy and the build chain; take only the rest.
    lockfile="$ROOT/build/requirements.no-ros.lock"
    mkdir -p "$ROOT/build"
    # numpy too: the distro's message packages are built against its numpy.
    grep -vE '^(ros-|colcon-|catkin-pkg|empy|lark-parser|numpy==)' "$LOCK" > "$lockfile"
  fi
  want="$(stamp_of "$lockfile")-$SYSTEM_ROS"
  if stamp_ok requirements "$want" && [ -f "$VENV/.era-requirements" ] &&
     [ "$(cat "$VENV/.era-requirements")" = "$want" ]; then
    return
  fi
  say "installing pinned requirements from $(basename "$LOCK") (torch is the CPU build)"
  # (this machine's pip config names local index folders that may be absent;
  # pip warns about each, so those lines are filtered)
  if ! "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check \
      --no-input --require-virtualenv -r "$lockfile" 2>&1 |
      { grep -v "^WARNING: Location '.*' is ignored" || true; }; then
    die "pip install -r $(basename "$lockfile") failed (see above)"
  fi
  printf '%s\n' "$want" > "$VENV/.era-requirements"
  stamp_set requirements "$want"
}

# The ROS message wheels' CMake exports hard-code the wheel builder's Python
# and numpy include directories; point them at this venv's. Idempotent: it
# rewrites only what still names the builder's paths, so it is safe to run
# after any later install of another message wheel.
fixup_cmake_exports() {
  [ "$SYSTEM_ROS" = 1 ] && return
  "$VENV/bin/python" "$ROOT/scripts/fixup_cmake_exports.py" "$VENV"
}

# --- the colcon workspace ------------------------------------------------------
build_workspace() {
  local inputs want
  # What a build depends on: interface definitions, CMake and package
  # manifests, setup.py/cfg (entry points), resource markers, launch files.
  # and package __init__.py files (new packages). Python modules need no
  # rebuild: --symlink-install points at src/.
  inputs=$(cd "$ROOT" && find src -type f \( -name '*.msg' -o -name '*.srv' -o -name '*.action' \
      -o -name CMakeLists.txt -o -name package.xml -o -name setup.py -o -name setup.cfg \
      -o -path '*/resource/*' -o -name '*.launch.py' -o -name __init__.py \) | LC_ALL=C sort)
  want="$( (cd "$ROOT" && printf '%s\n' "$inputs" && cat $inputs) | sha256sum | cut -d' ' -f1)-$SYSTEM_ROS"
  if stamp_ok workspace "$want" && [ -f "$ROOT/install/setup.sh" ]; then
    say "workspace up to date"
    return
  fi
  say "colcon build (era_msgs, era_sim, era_controller)"
  (
    if [ "$SYSTEM_ROS" = 1 ]; then
      # shellcheck disable=SC1091
      set +u; . "/opt/ros/${ROS_DISTRO:-kilted}/setup.bash"; set -u
    else
      export CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
      export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
    fi
    export PATH="$VENV/bin:$PATH"
    local colcon="$VENV/bin/colcon"
    [ -x "$colcon" ] || colcon="$(command -v colcon)" || die "colcon not found: apt-get install python3-colcon-common-extensions"
    "$colcon" --log-base "$ROOT/log" build \
      --base-paths "$ROOT/src" --build-base "$ROOT/build" --install-base "$ROOT/install" \
      --symlink-install --event-handlers console_direct- \
      --cmake-args -DPython3_EXECUTABLE="$VENV/bin/python" -DBUILD_TESTING=OFF \
      > "$ROOT/log/colcon-build.txt" 2>&1 || {
        tail -n 40 "$ROOT/log/colcon-build.txt" >&2
        die "colcon build failed; full log in log/colcon-build.txt"
      }
  )
  stamp_set workspace "$want"
}

write_env_sh() {
  local tmp="$ROOT/env.sh.tmp"
  cat > "$tmp" <<EOF
# Generated by scripts/setup.sh: source it to get the ERA environment.
#   . ./env.sh
# The venv, the built workspace (install/), and DDS discovery on loopback.
ERA_ROOT="$ROOT"
export VIRTUAL_ENV="$VENV"
export PATH="\$VIRTUAL_ENV/bin\${PATH:+:\$PATH}"
EOF
  if [ "$SYSTEM_ROS" = 1 ]; then
    cat >> "$tmp" <<'EOF'
. "/opt/ros/${ROS_DISTRO:-kilted}/setup.sh"
EOF
  else
    cat >> "$tmp" <<EOF
export AMENT_PREFIX_PATH="\$VIRTUAL_ENV\${AMENT_PREFIX_PATH:+:\$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="\$VIRTUAL_ENV\${CMAKE_PREFIX_PATH:+:\$CMAKE_PREFIX_PATH}"
EOF
  fi
  cat >> "$tmp" <<'EOF'
# The built workspace, through colcon's own setup script (PYTHONPATH,
# LD_LIBRARY_PATH, AMENT_PREFIX_PATH, CMAKE_PREFIX_PATH and the develop-mode
# hooks of --symlink-install), then the executables' lib/<pkg> on PATH.
if [ -f "$ERA_ROOT/install/setup.sh" ]; then
  COLCON_CURRENT_PREFIX="$ERA_ROOT/install" . "$ERA_ROOT/install/setup.sh"
fi
for _era_pkg in era_sim era_controller; do
  [ -d "$ERA_ROOT/install/$_era_pkg/lib/$_era_pkg" ] && PATH="$ERA_ROOT/install/$_era_pkg/lib/$_era_pkg:$PATH"
done
export PATH
unset _era_pkg
# DDS stays on this machine unless the user chose otherwise: Fast DDS over
# UDP on 127.0.0.1 and no shared memory (era_sim/dds.py owns these defaults;
# the nodes apply the same ones themselves).
if _era_dds="$("$VIRTUAL_ENV/bin/python" -m era_sim.dds --exports 2>/dev/null)"; then
  eval "$_era_dds"
else   # not built yet: at least keep discovery on this machine
  export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
fi
unset _era_dds
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
EOF
  if [ ! -f "$ROOT/env.sh" ] || ! cmp -s "$tmp" "$ROOT/env.sh"; then
    mv "$tmp" "$ROOT/env.sh"
    say "wrote env.sh (source it: . ./env.sh)"
  else
    rm -f "$tmp"
  fi
}

main() {
  mkdir -p "$ROOT/log" "$ROOT/build"
  check_prereqs
  make_venv
  install_requirements
  fixup_cmake_exports
  build_workspace
  write_env_sh
}

main "$@"
