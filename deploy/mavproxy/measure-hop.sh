#!/bin/bash
# Measure MAVProxy's hop with the project's mock: mock -> MAVProxy -> `avc-lander check`, once with
# MAVProxy's default modules and once with the wrapper's `--default-modules=signing`, ROUNDS times.
# Prints the check's TIMESYNC round trip and attitude rate rows. Loopback only.
#   deploy/mavproxy/measure-hop.sh [ROUNDS]        (from the repository root, with .venv)
set -u
ROUNDS=${1:-2}
ROOT=$(CDPATH= cd -- "$(dirname -- "$0")/../.." && pwd)
PY=$ROOT/.venv/bin/python
MAVPROXY=$ROOT/.venv/bin/mavproxy.py
WORK=$(mktemp -d "${TMPDIR:-/tmp}/measure-hop.XXXXXX")
free_port() { "$PY" -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
PIDS=""
cleanup() { for p in $PIDS; do kill "$p" 2>/dev/null; done; wait 2>/dev/null; rm -rf "$WORK"; }
trap cleanup EXIT
cd "$ROOT"
for round in $(seq 1 "$ROUNDS"); do
    for mods in default signing; do
        P1=$(free_port); P2=$(free_port); B=$(free_port)
        extra=""; [ "$mods" = signing ] && extra="--default-modules=signing"
        (cd "$WORK" && HOME=$WORK exec timeout 60 "$PY" "$MAVPROXY" --master=udpin:127.0.0.1:$P1 \
            --out=udp:127.0.0.1:$P2 --daemon --non-interactive --no-state --streamrate=-1 $extra \
            > "$WORK/mavproxy-$round-$mods.log" 2>&1) &
        R=$!
        sleep 1
        timeout 60 "$PY" -m companion.cli mock --target 127.0.0.1:$P1 --bind $B --bind-host 127.0.0.1 \
            --quiet --duration 50 > /dev/null 2>&1 &
        M=$!
        PIDS="$R $M"
        rows=$(timeout 60 "$PY" -m companion.cli check --connect udpin://127.0.0.1:$P2 --timeout 10 \
            --skip-planner --listen 5 | grep -E 'round trip \(TIMESYNC\)|vehicle attitude rate' | tr -s ' ')
        echo "round $round, modules $mods:"
        echo "$rows" | sed 's/^/    /'
        kill $R $M 2>/dev/null; wait $R $M 2>/dev/null
        PIDS=""
    done
done
