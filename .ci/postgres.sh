# Sourced by .ci/run and .ci/lowest: a throw-away PostgreSQL server for the distributed-tuning tests.
#
#     source .ci/postgres.sh
#     trap pg_stop EXIT; trap 'exit 130' INT; trap 'exit 143' TERM
#     pg_start            # exports TUNEKIT_TEST_POSTGRES_URL; a server that fails to start fails the caller
#
# The server listens on 127.0.0.1 only, its socket lies inside its own data folder, and it accepts
# only the user postgres with a random password made for this run (scram-sha-256), carried in the
# URL. pg_stop stops it (pg_ctl stop -m fast) and removes the folder; pg_start first does the same for
# a folder left by an earlier run whose script was killed (its owner process is gone). The server is
# installed from Debian's packages when it is missing.

PG_PREFIX=/tmp/tunekit-pg.
PG_DATA=""  # this run's folder: db/ (the cluster), the socket, log, owner (the pid of the script)

pg_bin() { ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1; }

pg_as_postgres() {  # the server refuses to run as root
    if [ "$(id -u)" = 0 ]; then su postgres -s /bin/sh -c "$*"; else sh -c "$*"; fi
}

pg_stop_folder() {  # stop the server of one folder and remove the folder; never fails
    local folder="$1" bin
    case "$folder" in "$PG_PREFIX"?*) ;; *) return 0 ;; esac  # only folders this script made
    bin="$(pg_bin)"
    if [ -n "$bin" ] && [ -f "$folder/db/postmaster.pid" ]; then
        pg_as_postgres "$bin/pg_ctl -D $folder/db -m fast -w stop" >/dev/null 2>&1 || true
    fi
    rm -rf -- "$folder" || true
}

pg_stop() {
    if [ -n "$PG_DATA" ]; then
        pg_stop_folder "$PG_DATA"
        PG_DATA=""
    fi
    return 0
}

pg_start() {  # [port]: default a free port on loopback
    local port bin password folder
    for folder in "$PG_PREFIX"*; do  # left by a run that was killed before its trap could run
        [ -d "$folder" ] || continue
        if [ -f "$folder/owner" ]; then
            kill -0 "$(cat "$folder/owner")" 2>/dev/null && continue  # its run is still going
        elif [ -z "$(find "$folder" -maxdepth 0 -mmin +1)" ]; then
            continue  # just made by a run that has yet to write its owner
        fi
        pg_stop_folder "$folder"
    done
    port="${1:-$(python -c "import socket; s = socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])")}"
    if [ -z "$(pg_bin)" ]; then
        (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql) >/dev/null
    fi
    bin="$(pg_bin)"
    PG_DATA="$(mktemp -d "${PG_PREFIX}XXXXXX")"
    echo "$$" > "$PG_DATA/owner"
    password="$(python -c "import secrets; print(secrets.token_urlsafe(24))")"
    (umask 077 && printf '%s\n' "$password" > "$PG_DATA/pwfile")
    if [ "$(id -u)" = 0 ]; then chown -R postgres "$PG_DATA"; fi
    pg_as_postgres "$bin/initdb -D $PG_DATA/db -U postgres --auth=scram-sha-256 --pwfile=$PG_DATA/pwfile" >/dev/null
    rm -f "$PG_DATA/pwfile"
    if ! pg_as_postgres "$bin/pg_ctl -D $PG_DATA/db -o '-p $port -k $PG_DATA -c listen_addresses=127.0.0.1' -l $PG_DATA/log -w start" >/dev/null; then
        cat "$PG_DATA/log" >&2 || true
        return 1
    fi
    PGPASSWORD="$password" "$bin/createdb" -h 127.0.0.1 -p "$port" -U postgres -w tunekit
    export TUNEKIT_TEST_POSTGRES_URL="postgresql+psycopg2://postgres:$password@127.0.0.1:$port/tunekit"
    echo "PostgreSQL on 127.0.0.1:$port, data in $PG_DATA (pg_stop stops it)" >&2
}

if [ "${BASH_SOURCE[0]}" = "$0" ]; then
    echo "source .ci/postgres.sh, then call pg_start and pg_stop (see its first lines)" >&2
    exit 2
fi
