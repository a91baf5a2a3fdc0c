#!/bin/sh
# Install avc-lander on a companion computer (idempotent; run it again to upgrade).
#
#   sudo deploy/install.sh                       # /opt/avc-lander, /etc/avc-lander, systemd units
#   deploy/install.sh --prefix ~/avc --no-systemd   # no root needed: everything under ~/avc
#   sudo deploy/install.sh --uninstall           # removes the prefix and the units, keeps the config
#
# Options:
#   --prefix DIR            install root (default /opt/avc-lander): DIR/venv, DIR/bin, DIR/share
#   --config-dir DIR        config directory (default /etc/avc-lander with the default prefix,
#                           else PREFIX/etc)
#   --python PY             interpreter for the venv (default python3; needs 3.11 or newer)
#   --system-site-packages  let the venv see the interpreter's packages (e.g. the distribution's
#                           python3-numpy/python3-scipy on a small ARM board)
#   --no-deps               install avc-lander itself only (its dependencies are there already)
#   --no-constraints        let pip choose the dependency versions (within pyproject's bounds)
#                           instead of the tested ones in deploy/constraints.txt, e.g. to keep the
#                           distribution's numpy/scipy with --system-site-packages
#   --wheels DIR            offline: install from the wheels in DIR only (pip --no-index); make
#                           DIR where the index is reachable, same Python and CPU architecture:
#                           pip download -d DIR -c deploy/constraints.txt . setuptools wheel [MAVProxy]
#   --with-mavproxy         also install MAVProxy into the venv (the router alternative)
#   --no-systemd            do not create the user or install units (also automatic when not
#                           root or when systemd is not running)
#   --uninstall             stop and remove the units and the prefix; the config is kept
#
# The project is installed from this checkout (the directory above deploy/), not from an index;
# its dependencies come from the package index (or --wheels) at the exact versions the tests passed
# with (deploy/constraints.txt; no matplotlib: plots are the [plot] extra, which the flight service
# does not need). The config is copied only if absent.
set -eu

SRC_DIR=$(CDPATH= cd -- "$(dirname -- "$0")/.." && pwd)
DEFAULT_PREFIX=/opt/avc-lander
PREFIX=$DEFAULT_PREFIX
CONFIG_DIR=
PYTHON=python3
SYSTEM_SITE=0
NO_DEPS=0
USE_CONSTRAINTS=1
WHEELS=
WITH_MAVPROXY=0
USE_SYSTEMD=1
UNINSTALL=0
SERVICE_USER=avc-lander
UNIT_DIR=/etc/systemd/system

say() { printf 'install.sh: %s\n' "$*"; }
die() { printf 'install.sh: error: %s\n' "$*" >&2; exit 2; }

while [ $# -gt 0 ]; do
    case "$1" in
        --prefix) [ $# -ge 2 ] || die "--prefix needs a directory"; PREFIX=$2; shift 2 ;;
        --prefix=*) PREFIX=${1#*=}; shift ;;
        --config-dir) [ $# -ge 2 ] || die "--config-dir needs a directory"; CONFIG_DIR=$2; shift 2 ;;
        --config-dir=*) CONFIG_DIR=${1#*=}; shift ;;
        --python) [ $# -ge 2 ] || die "--python needs an interpreter"; PYTHON=$2; shift 2 ;;
        --python=*) PYTHON=${1#*=}; shift ;;
        --wheels) [ $# -ge 2 ] || die "--wheels needs a directory"; WHEELS=$2; shift 2 ;;
        --wheels=*) WHEELS=${1#*=}; shift ;;
        --system-site-packages) SYSTEM_SITE=1; shift ;;
        --no-deps) NO_DEPS=1; shift ;;
        --no-constraints) USE_CONSTRAINTS=0; shift ;;
        --with-mavproxy) WITH_MAVPROXY=1; shift ;;
        --no-systemd) USE_SYSTEMD=0; shift ;;
        --uninstall) UNINSTALL=1; shift ;;
        -h|--help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done

case "$PREFIX" in
    /*) ;;
    *) PREFIX=$(pwd)/$PREFIX ;;
esac
PREFIX=${PREFIX%/}
[ -n "$PREFIX" ] && [ "$PREFIX" != "/" ] || die "refusing prefix '/'"
if [ -z "$CONFIG_DIR" ]; then
    if [ "$PREFIX" = "$DEFAULT_PREFIX" ]; then CONFIG_DIR=/etc/avc-lander; else CONFIG_DIR=$PREFIX/etc; fi
fi

# systemd only as root, with systemd running, and not disabled
if [ "$USE_SYSTEMD" = 1 ]; then
    if [ "$(id -u)" != 0 ]; then
        say "not root: skipping user and systemd units"; USE_SYSTEMD=0
    elif [ ! -d /run/systemd/system ] || ! command -v systemctl >/dev/null 2>&1; then
        say "systemd is not running: skipping user and units"; USE_SYSTEMD=0
    fi
fi

UNITS="avc-lander.service avc-lander-mavproxy.service mavlink-router.service"

if [ "$UNINSTALL" = 1 ]; then
    if [ "$USE_SYSTEMD" = 1 ]; then
        for u in $UNITS; do
            if [ -f "$UNIT_DIR/$u" ] && grep -q 'avc-lander' "$UNIT_DIR/$u"; then
                systemctl disable --now "$u" >/dev/null 2>&1 || true
                rm -f "$UNIT_DIR/$u"
                say "removed unit $u"
            fi
        done
        systemctl daemon-reload || true
    fi
    if [ -f "$PREFIX/.avc-lander-install" ]; then
        # only what this script made (it leaves a marker); a config dir inside the prefix stays
        rm -rf "$PREFIX/venv" "$PREFIX/bin" "$PREFIX/share" "$PREFIX/.avc-lander-install"
        rmdir "$PREFIX" 2>/dev/null || true
        say "removed the installation in $PREFIX"
    elif [ -e "$PREFIX/venv" ] || [ -e "$PREFIX/bin" ] || [ -e "$PREFIX/share" ]; then
        die "$PREFIX was not installed by install.sh; not removing it"
    else
        say "no installation in $PREFIX: nothing to remove"
    fi
    say "kept $CONFIG_DIR (configuration, keys) and the user '$SERVICE_USER'; remove them by hand:"
    say "  rm -r $CONFIG_DIR; userdel $SERVICE_USER"
    exit 0
fi

# ---------------------------------------------------------------- venv + package
command -v "$PYTHON" >/dev/null 2>&1 || die "python '$PYTHON' not found (install python3 >= 3.11, python3-venv)"
"$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' \
    || die "$PYTHON is $("$PYTHON" -c 'import sys; print(sys.version.split()[0])'); avc-lander needs Python >= 3.11"
[ -f "$SRC_DIR/pyproject.toml" ] || die "no pyproject.toml in $SRC_DIR (run deploy/install.sh from a checkout)"

mkdir -p "$PREFIX/bin" "$PREFIX/share"
touch "$PREFIX/.avc-lander-install"
if [ ! -x "$PREFIX/venv/bin/python" ]; then
    if [ "$SYSTEM_SITE" = 1 ]; then
        "$PYTHON" -m venv --system-site-packages "$PREFIX/venv"
    else
        "$PYTHON" -m venv "$PREFIX/venv"
    fi
    say "created venv $PREFIX/venv"
else
    say "venv $PREFIX/venv exists: upgrading in place"
fi

PIP="$PREFIX/venv/bin/python -m pip --disable-pip-version-check --no-input"
PIP_OPTS=""
[ -n "$WHEELS" ] && PIP_OPTS="--no-index --find-links $WHEELS"
[ "$NO_DEPS" = 1 ] && PIP_OPTS="$PIP_OPTS --no-deps"
CONSTRAINTS=$SRC_DIR/deploy/constraints.txt
if [ "$USE_CONSTRAINTS" = 1 ]; then
    [ -f "$CONSTRAINTS" ] || die "no $CONSTRAINTS (use --no-constraints to resolve versions freely)"
    PIP_OPTS="$PIP_OPTS -c $CONSTRAINTS"
fi
# a non-editable install from a copy: the checkout may move or change afterwards
BUILD_DIR=$(mktemp -d "${TMPDIR:-/tmp}/avc-lander-src.XXXXXX")
trap 'rm -rf "$BUILD_DIR"' EXIT
(cd "$SRC_DIR" && tar --exclude=.git --exclude=.venv --exclude='*.egg-info' --exclude=__pycache__ \
    --exclude=build --exclude=dist -cf - .) | (cd "$BUILD_DIR" && tar -xf -)
# shellcheck disable=SC2086  # PIP and PIP_OPTS are word lists
$PIP install --quiet $PIP_OPTS "$BUILD_DIR"
say "installed $("$PREFIX/venv/bin/python" -c 'import importlib.metadata as m; print("avc-lander", m.version("avc-lander"))')"
if [ "$WITH_MAVPROXY" = 1 ]; then
    # shellcheck disable=SC2086
    $PIP install --quiet $PIP_OPTS MAVProxy
    say "installed MAVProxy"
fi
ln -sf "$PREFIX/venv/bin/avc-lander" "$PREFIX/bin/avc-lander"
sed "s#/opt/avc-lander#$PREFIX#g" "$SRC_DIR/deploy/mavproxy/avc-lander-mavproxy" > "$PREFIX/bin/avc-lander-mavproxy"
chmod 0755 "$PREFIX/bin/avc-lander-mavproxy"
rm -rf "$PREFIX/share/deploy"
cp -R "$SRC_DIR/deploy" "$PREFIX/share/deploy"
[ -f "$SRC_DIR/README.md" ] && cp "$SRC_DIR/README.md" "$PREFIX/share/README.md"

# ---------------------------------------------------------------- config (never overwritten)
mkdir -p "$CONFIG_DIR"
for f in config.toml mavproxy/mavproxy.env; do
    dest="$CONFIG_DIR/$(basename "$f")"
    if [ -e "$dest" ]; then
        say "kept existing $dest"
    else
        cp "$SRC_DIR/deploy/$f" "$dest"
        say "wrote $dest"
    fi
done

# ---------------------------------------------------------------- user + units
if [ "$USE_SYSTEMD" = 1 ]; then
    if ! id "$SERVICE_USER" >/dev/null 2>&1; then
        useradd --system --user-group --home-dir /var/lib/avc-lander --no-create-home \
            --shell /usr/sbin/nologin "$SERVICE_USER"
        say "created system user $SERVICE_USER"
    fi
    if getent group dialout >/dev/null 2>&1; then usermod -a -G dialout "$SERVICE_USER"; fi
    chown -R root:"$SERVICE_USER" "$CONFIG_DIR"
    chmod 0750 "$CONFIG_DIR"
    for src in systemd/avc-lander.service mavproxy/avc-lander-mavproxy.service mavlink-router/mavlink-router.service; do
        u=$(basename "$src")
        if [ "$u" = mavlink-router.service ] && [ -f "$UNIT_DIR/$u" ] && ! grep -q 'avc-lander' "$UNIT_DIR/$u"; then
            say "kept the distribution's $UNIT_DIR/$u"; continue
        fi
        sed -e "s#/opt/avc-lander#$PREFIX#g" -e "s#/etc/avc-lander#$CONFIG_DIR#g" \
            "$SRC_DIR/deploy/$src" > "$UNIT_DIR/$u"
        chmod 0644 "$UNIT_DIR/$u"
    done
    systemctl daemon-reload
    say "units installed; enable a router and the service:"
    say "  systemctl enable --now avc-lander-mavproxy   (or mavlink-router, see deploy/mavlink-router/)"
    say "  systemctl enable --now avc-lander"
fi

"$PREFIX/bin/avc-lander" --help >/dev/null || die "the installed avc-lander does not start"
say "done: $PREFIX/bin/avc-lander check --config $CONFIG_DIR/config.toml"
