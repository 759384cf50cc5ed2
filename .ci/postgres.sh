#!/usr/bin/env bash
# Start a throwaway PostgreSQL server on loopback for the multi-worker Optuna storage test (tests/test_tuning.py).
# Exports nothing: it writes the URL to .ci/postgres_url, which the test reads (or SB3_HCMIX_POSTGRES_URL).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v pg_ctlcluster >/dev/null 2>&1 && ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
fi
PGBIN=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -n 1)
PORT=55432
URL="postgresql://postgres@127.0.0.1:$PORT/optuna_test"
if "$PGBIN/pg_isready" -q -h 127.0.0.1 -p "$PORT"; then  # already running (a developer's machine)
  echo "$URL" > .ci/postgres_url
  echo "PostgreSQL already running on 127.0.0.1:$PORT"
  exit 0
fi
DATA=$(mktemp -d /tmp/sb3hcmix-pg.XXXXXX)
chown postgres "$DATA"
su postgres -c "$PGBIN/initdb -D $DATA -A trust -U postgres" >/dev/null
su postgres -c "$PGBIN/pg_ctl -D $DATA -o '-p $PORT -k /tmp -c listen_addresses=127.0.0.1' -l $DATA/log -w start" >/dev/null
su postgres -c "$PGBIN/createdb -h 127.0.0.1 -p $PORT -U postgres optuna_test"
echo "$URL" > .ci/postgres_url
echo "PostgreSQL running on 127.0.0.1:$PORT"
