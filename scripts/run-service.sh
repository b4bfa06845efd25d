#!/usr/bin/env bash
# `make run`: the planning service on the embedded default (SQLite and a filesystem broker under ./var,
# no server needed): migrations, one worker in the background, the API in the foreground.
# Set DATABASE_URL and BROKER_URL (PostgreSQL, Redis) for the distributed deployment instead.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
HOST=${HOST:-127.0.0.1}
PORT=${PORT:-8000}
URL="http://$HOST:$PORT"
"$BIN/spiral-inspect" migrate
"$BIN/spiral-inspect" worker --log-level warning &
worker=$!
# the worker goes when the API stops (Ctrl-C)
stop_worker() { kill "$worker" 2>/dev/null || true; wait "$worker" 2>/dev/null || true; }
trap stop_worker EXIT
trap 'exit 130' INT TERM
cat <<MSG

spiral-inspect service on $URL (API docs: $URL/docs, OpenAPI: $URL/openapi.json); Ctrl-C stops it.
Plan the sample mesh:

  curl -s -F mesh=@samples/tower_two_arms.stl -F 'params={"view_distance": 15}' $URL/plans
  curl -s $URL/plans/<id>                          # status and progress; poll until "succeeded"
  curl -s -o plan.json $URL/plans/<id>/plan        # the plan document (spiral-inspect/plan@1)
  curl -s -OJ $URL/plans/<id>/exports/csv          # the flown path, local frame

MSG
"$BIN/spiral-inspect" serve --host "$HOST" --port "$PORT"
