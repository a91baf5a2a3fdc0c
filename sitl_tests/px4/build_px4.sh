#!/usr/bin/env bash
# Build genuine PX4 SITL (SIH, airframe sihsim_quadx) outside this repo.
#
# Follows ../shared/PX4-SITL.md ("Build" section), i.e. /work/shared/PX4-SITL.md.
# PX4 code and any build of it are NEVER committed to this repo: everything goes
# into $BUILD (default /work/px4build), outside the working tree.
#
# Inputs are local bare git mirrors (as returned by the `fetch` tool for
# github:<owner>/<name>); override any of them through the env vars below.
#
# Usage:
#   sitl_tests/px4/build_px4.sh            # re-runnable: finished steps are skipped
#   BUILD=/somewhere/else sitl_tests/px4/build_px4.sh
#   MAKE_NICE=0 sitl_tests/px4/build_px4.sh   # make without `nice` (default: nice -n 10)
#
# Result: $BUILD/PX4-Autopilot/build/px4_sitl_default/bin/px4
#
# Then run the PX4 suite from the repo root:
#   AVC_PX4_BUILD=$BUILD/PX4-Autopilot/build/px4_sitl_default \
#     .venv/bin/python -m pytest -q -p no:randomly sitl_tests/px4 sitl_tests/test_pilot_px4.py -rA
set -euo pipefail

# --- inputs ------------------------------------------------------------------
MIRROR=${MIRROR:-/work/.mirror}
PX4_MIRROR=${PX4_MIRROR:-$MIRROR/UM-iRaL+PX4-Autopilot-2026/repo}      # upstream main @ 02e73e3b
MAVLINK_MIRROR=${MAVLINK_MIRROR:-$MIRROR/mavlink+mavlink/repo}
PYMAVLINK_MIRROR=${PYMAVLINK_MIRROR:-$MIRROR/ArduPilot+pymavlink/repo}
LIBEVENTS_MIRROR=${LIBEVENTS_MIRROR:-$MIRROR/mavlink+libevents/repo}
GPSDRIVERS_MIRROR=${GPSDRIVERS_MIRROR:-$MIRROR/PX4+PX4-GPSDrivers/repo}
HEATSHRINK_MIRROR=${HEATSHRINK_MIRROR:-$MIRROR/PX4+heatshrink/repo}
BUILD=${BUILD:-/work/px4build}
MAKE_NICE=${MAKE_NICE:-10}

PX4_COMMIT=02e73e3b            # expected PX4 snapshot (prefix)
SRC=$BUILD/PX4-Autopilot
VENV=$BUILD/venv
BIN=$SRC/build/px4_sitl_default/bin/px4

log() { printf '[build_px4] %s\n' "$*" >&2; }

for m in "$PX4_MIRROR" "$MAVLINK_MIRROR" "$PYMAVLINK_MIRROR" "$LIBEVENTS_MIRROR" \
         "$GPSDRIVERS_MIRROR" "$HEATSHRINK_MIRROR"; do
    git -C "$m" rev-parse --git-dir >/dev/null 2>&1 || { log "not a git mirror: $m"; exit 1; }
done
mkdir -p "$BUILD"

# checkout_present <repo> <commit>: detach HEAD at <commit> and check out every
# blob of its tree that the object store actually has. The mirrors are
# snapshots with a few blobs missing (PX4: ~10 docs assets and gyro_fft's CMSIS
# table; pymavlink: a swift test .tlog), so a plain checkout fails (PX4) or
# silently exits 0 with a partial tree (pymavlink). Missing paths are logged.
checkout_present() {
    local repo=$1 commit=$2 tmp
    tmp=$(mktemp -d)
    git -C "$repo" update-ref --no-deref HEAD "$commit"
    # "<mode> <type> <sha>\t<path>" NUL-separated; keep blobs only (gitlinks are
    # submodules, placed separately).
    git -C "$repo" ls-tree -r -z HEAD \
        | python3 -c '
import sys
recs = sys.stdin.buffer.read().split(b"\0")
with open(sys.argv[1], "wb") as shas, open(sys.argv[2], "wb") as paths:
    for r in recs:
        if not r:
            continue
        meta, path = r.split(b"\t", 1)
        mode, typ, sha = meta.split(b" ")
        if typ == b"blob":
            shas.write(sha + b"\n")
            paths.write(sha + b" " + path + b"\0")
' "$tmp/shas" "$tmp/paths"
    # cat-file --batch-check prints "<sha> missing" for absent objects.
    git -C "$repo" cat-file --batch-check='%(objectname) %(objecttype)' <"$tmp/shas" \
        | awk '$2 == "missing" {print $1}' | sort -u >"$tmp/missing"
    python3 -c '
import sys
missing = set(open(sys.argv[1], "rb").read().split())
keep, skipped = [], []
for r in open(sys.argv[2], "rb").read().split(b"\0"):
    if not r:
        continue
    sha, path = r.split(b" ", 1)
    (skipped if sha in missing else keep).append(path)
open(sys.argv[3], "wb").write(b"\0".join(keep) + b"\0")
for p in skipped:
    sys.stderr.write("[build_px4]   missing blob, not checked out: %s\n" % p.decode(errors="replace"))
' "$tmp/missing" "$tmp/paths" "$tmp/keep"
    # Literal pathspecs: file names may contain glob characters.
    git -C "$repo" --literal-pathspecs checkout -q HEAD \
        --pathspec-from-file="$tmp/keep" --pathspec-file-nul
    rm -rf "$tmp"
}

# --- 1. PX4 sources: clone without checkout, then check out all present blobs --
if [ ! -d "$SRC/.git" ]; then
    log "cloning $PX4_MIRROR -> $SRC (no checkout)"
    git clone --no-checkout "$PX4_MIRROR" "$SRC"
fi
head=$(git -C "$SRC" rev-parse HEAD)
case $head in
    "$PX4_COMMIT"*) ;;
    *) log "WARNING: PX4 HEAD is $head, PX4-SITL.md documents $PX4_COMMIT" ;;
esac
# Marker file makes this step skippable on re-runs.
if [ ! -f "$SRC/.git/px4_checkout_done" ]; then
    log "checking out PX4 ${head:0:8} minus missing blobs"
    checkout_present "$SRC" "$head"
    touch "$SRC/.git/px4_checkout_done"
fi

# --- 2. submodules at their pins (pins read from the gitlinks in the tree) ----
# place <superproject> <path> <mirror>: clone --no-checkout, check out the pin.
place() {
    local super=$1 path=$2 mirror=$3 pin dir
    pin=$(git -C "$super" rev-parse "HEAD:$path")
    dir=$super/$path
    if [ -f "$dir/.git/px4_checkout_done" ] \
        && [ "$(git -C "$dir" rev-parse HEAD 2>/dev/null)" = "$pin" ]; then
        log "submodule $path already at ${pin:0:8}"
        return
    fi
    log "submodule $path <- $mirror @ ${pin:0:8}"
    rm -rf "$dir"
    git clone -q --no-checkout "$mirror" "$dir"
    git -C "$dir" rev-parse --verify -q "$pin^{commit}" >/dev/null \
        || { log "pin $pin not in $mirror"; exit 1; }
    checkout_present "$dir" "$pin"
    touch "$dir/.git/px4_checkout_done"
}
place "$SRC" src/modules/mavlink/mavlink "$MAVLINK_MIRROR"                        # 51a47ee9
place "$SRC/src/modules/mavlink/mavlink" pymavlink "$PYMAVLINK_MIRROR"            # 5977f445 (tools/mavgen.py)
place "$SRC" src/lib/events/libevents "$LIBEVENTS_MIRROR"                         # 9ef591c4
place "$SRC" src/drivers/gps/devices "$GPSDRIVERS_MIRROR"                         # 5ed844c3
place "$SRC" src/lib/heatshrink/heatshrink "$HEATSHRINK_MIRROR"                   # 052e6de7

# --- 3. board config: drop modules that need missing blobs / absent deps -------
BOARD=$SRC/boards/px4/sitl/default.px4board
for opt in MODULES_GYRO_FFT MODULES_UXRCE_DDS_CLIENT MODULES_SIMULATION_GZ_MSGS \
           MODULES_SIMULATION_GZ_BRIDGE MODULES_SIMULATION_GZ_PLUGINS; do
    # Only touch the file when a change is needed: a new mtime makes the next
    # make re-run kconfig/cmake and rebuild.
    if grep -qx "CONFIG_${opt}=n" "$BOARD"; then
        continue
    elif grep -q "^CONFIG_${opt}=" "$BOARD"; then
        sed -i "s/^CONFIG_${opt}=.*/CONFIG_${opt}=n/" "$BOARD"
    else
        echo "CONFIG_${opt}=n" >>"$BOARD"
    fi
done
log "board options set to =n in boards/px4/sitl/default.px4board"

# --- 4. build venv ------------------------------------------------------------
if [ ! -f "$VENV/.deps_done" ]; then
    log "creating build venv $VENV"
    python3 -m venv "$VENV"
    "$VENV/bin/python" -m pip install -q --upgrade pip
    "$VENV/bin/python" -m pip install -q kconfiglib jinja2 empy==3.3.4 pyros-genmsg \
        jsonschema future pyyaml packaging numpy
    touch "$VENV/.deps_done"
fi

# --- 5. build (incremental on re-runs) ------------------------------------------
log "make px4_sitl_default (nice -n $MAKE_NICE)"
start=$(date +%s)
(
    cd "$SRC"
    export PATH="$VENV/bin:$PATH"
    export GIT_SUBMODULES_ARE_EVIL=1
    if [ "$MAKE_NICE" != 0 ]; then
        nice -n "$MAKE_NICE" make px4_sitl_default
    else
        make px4_sitl_default
    fi
)
log "make finished in $(( $(date +%s) - start )) s"

[ -x "$BIN" ] || { log "build did not produce $BIN"; exit 1; }
log "OK: $BIN"
echo "$BIN"
