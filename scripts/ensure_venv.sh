#!/usr/bin/env bash
# Create or update the project's virtual environment (.venv, Python 3.11) so that it matches
# requirements/requirements.txt + requirements/constraints.txt and holds flexarm_ros in editable
# mode (console scripts `flexarm` and the node executables in .venv/bin).
#
# Usage: scripts/ensure_venv.sh [--recreate] [--freeze]
#   (no option)  set up or update .venv; returns at once when nothing changed since the last run
#                (a stamp in .venv holds the hash of the requirement files and setup.py/setup.cfg).
#   --recreate   delete .venv first and build it from scratch.
#   --freeze     after setting up, rewrite requirements/constraints.txt from `pip freeze` of .venv.
# Environment: FLEXARM_VENV (venv path, default <repo>/.venv), FLEXARM_PYTHON (interpreter used to
# create it, default python3.11: the ros-jazzy-* wheels are built for CPython 3.11 only).
# Progress goes to stderr, so the stdout of `./run.sh demo` stays the program's own.
set -euo pipefail

repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv=${FLEXARM_VENV:-$repo/.venv}
python_cmd=${FLEXARM_PYTHON:-python3.11}
requirements=$repo/requirements/requirements.txt
constraints=$repo/requirements/constraints.txt
stamp=$venv/.flexarm_requirements.sha256

recreate=0
freeze=0
for arg in "$@"; do
  case $arg in
    --recreate) recreate=1 ;;
    --freeze) freeze=1 ;;
    -h | --help) sed -n '2,14p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "ensure_venv: unknown option '$arg' (see --help)" >&2; exit 2 ;;
  esac
done

log() { echo "ensure_venv: $*" >&2; }

# What the installed state depends on; the repo path is part of it because the editable install
# and the scripts' shebangs point into it.
wanted_hash() {
  {
    echo "$repo"
    cat "$requirements" "$constraints" "$repo/setup.py" "$repo/setup.cfg"
  } | sha256sum | cut -d' ' -f1
}

up_to_date() {
  [[ -x $venv/bin/python && -f $stamp && $(cat "$stamp") == "$(wanted_hash)" ]]
}

write_constraints() {
  log "writing $constraints from pip freeze of $venv"
  local frozen
  frozen=$("$venv/bin/python" -m pip freeze --all --exclude-editable --exclude flexarm_ros)
  # Leave out the metadata that the ros-* wheels carry inside them (rclpy-*.egg-info, std_msgs-...):
  # pip did not install those names (no INSTALLER file), the ros-* pins already fix them, and
  # some of their versions differ from the wheel's (rclpy 7.1.5 inside ros-rclpy 7.1.6).
  "$venv/bin/python" - "$constraints" "$frozen" <<'PY'
import importlib.metadata as md
import re
import sys

path, frozen = sys.argv[1], sys.argv[2]


def norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


installed_by_pip = {norm(d.metadata["Name"]) for d in md.distributions() if d.read_text("INSTALLER")}
lines = [
    line
    for line in frozen.splitlines()
    if line and not line.startswith("#") and norm(line.split("==")[0]) in installed_by_pip
]
header = [
    "# Exact versions of every package in .venv (generated: scripts/ensure_venv.sh --freeze).",
    "# Used as `pip install -r requirements/requirements.txt -c requirements/constraints.txt`.",
    "# Regenerate after changing requirements.txt; flexarm_ros itself and the metadata embedded",
    "# in the ros-* wheels (rclpy, std_msgs, ... without an INSTALLER record) are left out.",
]
with open(path, "w", encoding="utf-8") as stream:
    stream.write("\n".join(header + sorted(lines, key=str.lower)) + "\n")
print(f"ensure_venv: {len(lines)} pins written", file=sys.stderr)
PY
}

if ((recreate == 0 && freeze == 0)) && up_to_date; then
  exit 0
fi

mkdir -p "$venv"
# Serialise concurrent runs (two ./run.sh at once) on a lock inside the venv directory.
if command -v flock >/dev/null 2>&1; then
  exec 9>"$venv/.flexarm_ensure_venv.lock"
  flock 9
fi

if ((recreate)); then
  log "removing $venv"
  find "$venv" -mindepth 1 -maxdepth 1 ! -name .flexarm_ensure_venv.lock -exec rm -rf {} +
fi

if [[ ! -x $venv/bin/python ]]; then
  if ! command -v "$python_cmd" >/dev/null 2>&1; then
    echo "ERROR: '$python_cmd' was not found on PATH; flexarm_ros needs CPython 3.11 (the" \
      "ros-jazzy-* wheels are cp311 only). Install Python 3.11 or set FLEXARM_PYTHON." >&2
    exit 1
  fi
  log "creating $venv with $(command -v "$python_cmd")"
  "$python_cmd" -m venv "$venv"
fi

if ! "$venv/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
  echo "ERROR: $venv/bin/python is $("$venv/bin/python" -V 2>&1), not Python 3.11; remove the" \
    "venv or run scripts/ensure_venv.sh --recreate." >&2
  exit 1
fi

if ((recreate)) || ! up_to_date; then
  rm -f "$stamp"
  pip=("$venv/bin/python" -m pip --disable-pip-version-check)
  log "installing pip and the requirements (constraints: ${constraints#"$repo"/})"
  "${pip[@]}" install --quiet --progress-bar off --upgrade pip -c "$constraints" >&2
  "${pip[@]}" install --quiet --progress-bar off -r "$requirements" -c "$constraints" >&2
  # PEP 660 editable install: pip puts the console scripts in .venv/bin (setup.cfg's [develop]
  # script_dir only applies to the legacy `setup.py develop`; colcon's install honours [install]).
  log "installing flexarm_ros in editable mode"
  "${pip[@]}" install --quiet --progress-bar off --no-deps -e "$repo" >&2
  scripts=$("$venv/bin/python" -c 'import importlib.metadata as md
print(" ".join(e.name for e in md.distribution("flexarm_ros").entry_points
               if e.group == "console_scripts"))')
  for exe in $scripts; do
    if [[ ! -x $venv/bin/$exe ]]; then
      echo "ERROR: the editable install did not create $venv/bin/$exe." >&2
      exit 1
    fi
  done
  wanted_hash >"$stamp"
  log "ready: $venv (console scripts: $scripts)"
fi

if ((freeze)); then
  write_constraints
  wanted_hash >"$stamp"
fi
