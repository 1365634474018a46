#!/usr/bin/env bash
# Start a throwaway PostgreSQL server on localhost for the sweep's fault-tolerance test.
#
#   eval "$(.ci/postgres.sh)"          # installs/initializes/starts if needed, exports the URL
#   python -m pytest tests/test_experiments_sweep.py   # now also runs against PostgreSQL
#   .ci/postgres.sh --stop              # stop the server
#
# stdout carries only the line `export SB3_QTOPT_TEST_POSTGRES_URL=postgresql://...`; progress goes to
# stderr. Idempotent: a server already running on the port is reused. Installs the `postgresql` apt
# package when no server binaries are found (needs root), and runs the server as a non-root user
# (`postgres` when it exists, else the current user). Settings: PGPORT (default 55432),
# SB3_QTOPT_PGDATA (default /tmp/sb3-qtopt-pgdata), SB3_QTOPT_PGDB (default sb3_qtopt_test).
set -euo pipefail

PORT="${PGPORT:-55432}"
DATA="${SB3_QTOPT_PGDATA:-/tmp/sb3-qtopt-pgdata}"
DB="${SB3_QTOPT_PGDB:-sb3_qtopt_test}"
log() { echo "[postgres.sh] $*" >&2; }

find_bin() {
  local dir
  dir="$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1 || true)"
  if [ -n "$dir" ] && [ -x "$dir/initdb" ]; then echo "$dir"; return; fi
  if command -v initdb >/dev/null 2>&1; then dirname "$(command -v initdb)"; fi
}

BIN="$(find_bin)"
if [ -z "$BIN" ]; then
  if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
    log "no PostgreSQL server binaries and cannot apt-get install them (need root and apt-get)"; exit 1
  fi
  log "installing postgresql with apt-get"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >&2
  apt-get install -y -qq postgresql >&2
  BIN="$(find_bin)"
  [ -n "$BIN" ] || { log "postgresql installed but initdb not found"; exit 1; }
fi

# The server refuses to run as root: use the `postgres` system user when we are root.
if [ "$(id -u)" -eq 0 ]; then
  RUN_USER=postgres
  id "$RUN_USER" >/dev/null 2>&1 || useradd --system --home-dir /var/lib/postgresql --shell /bin/sh "$RUN_USER"
  as_user() { runuser -u "$RUN_USER" -- "$@"; }
else
  as_user() { "$@"; }
fi

if [ "${1:-}" = "--stop" ]; then
  as_user "$BIN/pg_ctl" -D "$DATA" -m fast stop >&2 || true
  exit 0
fi

if [ ! -f "$DATA/PG_VERSION" ]; then
  log "initializing $DATA"
  mkdir -p "$DATA"
  [ "$(id -u)" -eq 0 ] && chown "$RUN_USER" "$DATA"
  chmod 700 "$DATA"
  as_user "$BIN/initdb" -D "$DATA" -U postgres -A trust --no-sync >&2
fi

if ! as_user "$BIN/pg_ctl" -D "$DATA" status >/dev/null 2>&1; then
  log "starting server on localhost:$PORT"
  as_user "$BIN/pg_ctl" -D "$DATA" -l "$DATA/server.log" -w -t 60 \
    -o "-p $PORT -k /tmp -c listen_addresses=localhost -c fsync=off" start >&2
fi

if ! as_user "$BIN/psql" -h localhost -p "$PORT" -U postgres -tAc "SELECT 1 FROM pg_database WHERE datname='$DB'" | grep -q 1; then
  as_user "$BIN/createdb" -h localhost -p "$PORT" -U postgres "$DB" >&2
fi

URL="postgresql://postgres@localhost:$PORT/$DB"
log "ready: $URL"
echo "export SB3_QTOPT_TEST_POSTGRES_URL=$URL"
