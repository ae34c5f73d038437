#!/usr/bin/env bash
# Set up, or bring up to date, everything this checkout needs to run and test, in .venv:
#   1. a Python 3.11 virtual environment (the ROS 2 Jazzy wheels are built for CPython 3.11);
#   2. the pinned packages of requirements/ (ROS 2 Jazzy from PyPI wheels, numpy, scipy, ...),
#      installed with uv (pip only if uv itself cannot be installed);
#   3. the interface package msg_defs/ (prs3_calibration_msgs), built with CMake and installed
#      into .venv, which the ROS wheels turn into a ROS prefix;
#   4. prs3_calibration itself, as an editable install (code changes need no new bootstrap).
# Each step is keyed by a hash of its inputs (stamp files in .venv/.bootstrap/); a step whose
# inputs did not change is skipped, so a second run only hashes files and changes nothing.
#
# Needs: python3.11 with venv, cmake >= 3.19, a C/C++ compiler, network access to PyPI.
# Environment: PYTHON=/path/to/python3.11 to choose the interpreter.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
VENV="$ROOT/.venv"
STAMPS="$VENV/.bootstrap"
LOGS="$ROOT/build/bootstrap-logs"
MSGS_BUILD="$ROOT/build/msg_defs"
REQ="$ROOT/requirements"
cd "$ROOT"

say() { printf 'bootstrap: %s\n' "$*"; }
die() { printf 'bootstrap: ERROR: %s\n' "$*" >&2; exit 1; }

# Run a step quietly into a log; show the log's end if it fails.
run_logged() {
    local log="$LOGS/$1.log"
    shift
    mkdir -p "$LOGS"
    if ! "$@" >"$log" 2>&1; then
        tail -n 40 "$log" >&2
        die "step failed: $* (full log: $log)"
    fi
}

# Hash of the names and contents of the given files, in sorted order.
hash_files() {
    local files=("$@")
    { printf '%s\n' "${files[@]}" | LC_ALL=C sort | while read -r f; do
          printf '%s ' "$f"; sha256sum <"$f"
      done; } | sha256sum | cut -d' ' -f1
}

stamp_matches() { [ -f "$STAMPS/$1" ] && [ "$(cat "$STAMPS/$1")" = "$2" ]; }
write_stamp() { mkdir -p "$STAMPS"; printf '%s\n' "$2" >"$STAMPS/$1"; }

find_python() {
    local candidate
    for candidate in ${PYTHON:-} python3.11 python3; do
        if command -v "$candidate" >/dev/null 2>&1 &&
            "$candidate" -c 'import sys, venv; sys.exit(sys.version_info[:2] != (3, 11))' \
                2>/dev/null; then
            # The interpreter itself, not a wrapper such as a pyenv shim.
            "$candidate" -c 'import sys; print(sys.executable)'
            return 0
        fi
    done
    return 1
}

# --- 1. virtual environment -------------------------------------------------------------------
if ! "$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null
then
    python=$(find_python) || die 'need CPython 3.11 with venv (the ROS 2 Jazzy wheels are cp311);'\
' set PYTHON=/path/to/python3.11'
    say "creating $VENV with $python"
    rm -rf "$VENV"
    "$python" -m venv "$VENV"
fi
# colcon must not take the ROS packages inside .venv/ or build/ for packages of this workspace.
mkdir -p "$ROOT/build"
for folder in "$VENV" "$ROOT/build"; do
    [ -e "$folder/COLCON_IGNORE" ] || touch "$folder/COLCON_IGNORE"
done
PY="$VENV/bin/python"

# --- 2. pinned packages -----------------------------------------------------------------------
# Install into the venv with uv when it is there (seconds), else with the venv's pip.
venv_install() {
    if [ -x "$VENV/bin/uv" ]; then
        "$VENV/bin/uv" pip install --python "$PY" "$@"
    else
        "$PY" -m pip install "$@"
    fi
}

deps_key=$(hash_files "$REQ"/*.txt)
if ! stamp_matches deps "$deps_key"; then
    say 'installing pinned packages (requirements/)'
    rm -f "$STAMPS/msgs" "$STAMPS/package"   # both depend on what is installed here
    mkdir -p "$LOGS"
    if ! "$PY" -m pip install -r "$REQ/bootstrap.txt" >"$LOGS/uv-install.log" 2>&1; then
        say "could not install uv (see $LOGS/uv-install.log); falling back to pip (slower)"
    fi
    run_logged deps venv_install -r "$REQ/requirements.txt" \
        -c "$REQ/ros-jazzy-constraints.txt" -c "$REQ/python-constraints.txt"
    run_logged pip-check "$PY" -m pip check
    write_stamp deps "$deps_key"
fi

# --- 3. interface package prs3_calibration_msgs -----------------------------------------------
mapfile -t msg_files < <(find msg_defs -type f -not -path 'msg_defs/build/*')
msgs_key=$(hash_files "${msg_files[@]}")
if ! stamp_matches msgs "$msgs_key"; then
    say 'building msg_defs/ (prs3_calibration_msgs) into .venv'
    command -v cmake >/dev/null || die 'need cmake >= 3.19 and a C/C++ compiler'\
' (Debian: apt-get install cmake g++)'
    # The venv is the ROS prefix: find the wheels' CMake packages and the ament index there.
    export CMAKE_PREFIX_PATH="$VENV" AMENT_PREFIX_PATH="$VENV" PATH="$VENV/bin:$PATH"
    run_logged msgs-configure cmake -S msg_defs -B "$MSGS_BUILD" \
        -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX="$VENV" \
        -DPython3_EXECUTABLE="$PY" -DBUILD_TESTING=OFF
    run_logged msgs-build cmake --build "$MSGS_BUILD" --parallel 2
    run_logged msgs-install cmake --install "$MSGS_BUILD"
    write_stamp msgs "$msgs_key"
fi

# --- 4. prs3_calibration (editable) -----------------------------------------------------------
package_key=$(hash_files setup.py setup.cfg)
if ! stamp_matches package "$package_key"; then
    say 'installing prs3_calibration (editable) into .venv'
    # No build isolation: build with the pinned setuptools, offline, in seconds.
    run_logged package venv_install --no-deps --no-build-isolation --editable "$ROOT"
    run_logged pip-check "$PY" -m pip check
    write_stamp package "$package_key"
fi

# An editable install leaves out setup.py's data_files. Link them into the venv prefix instead,
# as `colcon build --symlink-install` does, so that edits of config/ are seen at once.
link() {   # link TARGET NAME: make NAME a symbolic link to TARGET unless it already is one
    [ "$(readlink "$2" 2>/dev/null)" = "$1" ] && return 0
    mkdir -p "$(dirname "$2")"
    ln -sfn "$1" "$2"
}
share="$VENV/share/prs3_calibration"
index="$VENV/share/ament_index/resource_index/packages"
link "$ROOT/resource/prs3_calibration" "$index/prs3_calibration"
link "$ROOT/package.xml" "$share/package.xml"
link "$ROOT/config" "$share/config"
link "$ROOT/launch" "$share/launch"
# Where `ros2 run` and `ros2 pkg executables` look (colcon installs get it from setup.cfg's
# script_dir): the console scripts the editable install put in bin/.
for executable in driver_sim detector calibrator prs3-calib; do
    link "$VENV/bin/$executable" "$VENV/lib/prs3_calibration/$executable"
done

say "ready: $VENV"
