#!/usr/bin/env bash
# Start a throw-away PostgreSQL server on 127.0.0.1 for the distributed-tuning tests and print
# its SQLAlchemy URL. Installs the server from Debian's packages when it is missing.
set -euo pipefail
# a free port on loopback unless one is given (a server left from an earlier run keeps its own)
port="${1:-$(python -c "import socket; s = socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])")}"
if ! ls -d /usr/lib/postgresql/*/bin >/dev/null 2>&1; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql) >/dev/null
fi
bin=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -n 1)
data=$(mktemp -d /tmp/tunekit-pg.XXXXXX)
chown postgres "$data"
run_as_postgres() { if [ "$(id -u)" = 0 ]; then su postgres -s /bin/sh -c "$*"; else sh -c "$*"; fi; }
run_as_postgres "$bin/initdb -D $data/db -A trust -U postgres" >/dev/null
run_as_postgres "$bin/pg_ctl -D $data/db -o '-p $port -k $data -c listen_addresses=127.0.0.1' -l $data/log -w start" >/dev/null
run_as_postgres "$bin/createdb -h 127.0.0.1 -p $port -U postgres tunekit"
echo "postgresql+psycopg2://postgres@127.0.0.1:$port/tunekit"
