#!/usr/bin/env bash
# Start (`.ci/ray.sh start`) or stop (`.ci/ray.sh stop`) a throwaway one-machine Ray cluster for the sweep test
# (tests/test_ray.py), like .ci/postgres.sh does for PostgreSQL. Exports nothing: start writes the address to
# .ci/ray_address and the cluster's auth token to .ci/ray_auth_token, which the test reads.
#
# Ray advertises and binds its ports on the machine's address even when told 127.0.0.1 (it resolves loopback to a
# reachable address on purpose), so the cluster is closed by Ray's token authentication instead: a fresh random
# token, readable by this user only. 2 CPUs: the test's runs use one each.
set -euo pipefail
cd "$(dirname "$0")/.."
PORT=56379
export RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH="$PWD/.ci/ray_auth_token"
case "${1:-start}" in
  start)
    if [ -f .ci/ray_started ]; then  # left by an earlier start of this script whose stop did not run
      ray stop --force >/dev/null 2>&1 || true
      rm -f .ci/ray_started
    fi
    (umask 077 && python -c "import secrets; print(secrets.token_hex(32))" > .ci/ray_auth_token)
    TMP=$(mktemp -d /tmp/sb3hcmix-ray.XXXXXX)  # short: Ray's socket paths live under it
    t0=$(date +%s.%N)
    ray start --head --port "$PORT" --num-cpus 2 --include-dashboard=false --disable-usage-stats \
      --temp-dir "$TMP" >"$TMP/start.log" 2>&1 || { cat "$TMP/start.log"; exit 1; }
    echo "$TMP" > .ci/ray_started
    echo "127.0.0.1:$PORT" > .ci/ray_address
    echo "Ray cluster running on port $PORT (2 CPUs, started in $(python -c "print(f'{$(date +%s.%N) - $t0:.1f}')") s)"
    ;;
  stop)
    # only a cluster this script started: `ray stop` ends every Ray process of this user on the machine
    if [ -f .ci/ray_started ]; then
      ray stop --force >/dev/null 2>&1 || true
      rm -rf "$(cat .ci/ray_started)"
      rm -f .ci/ray_started .ci/ray_address .ci/ray_auth_token
      echo "Ray cluster stopped"
    fi
    ;;
  *)
    echo "usage: $0 start|stop" >&2
    exit 2
    ;;
esac
