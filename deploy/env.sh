# Source this (". deploy/env.sh") to talk to the vss Prefect server that deploy/serve
# starts: it sets PREFECT_HOME (the server's SQLite database and results live under
# work/prefect/ of this checkout), PREFECT_API_URL (loopback) and the VSS_* defaults
# that deploy/prefect.yaml reads.  Every variable may be set before sourcing.
_vss_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
export VSS_ROOT="${VSS_ROOT:-$_vss_root}"
export VSS_PREFECT_PORT="${VSS_PREFECT_PORT:-4200}"
export PREFECT_HOME="${PREFECT_HOME:-$VSS_ROOT/work/prefect}"
export PREFECT_API_URL="${PREFECT_API_URL:-http://127.0.0.1:$VSS_PREFECT_PORT/api}"
export PREFECT_SERVER_API_HOST=127.0.0.1
export PREFECT_SERVER_API_PORT="$VSS_PREFECT_PORT"
export PREFECT_API_DATABASE_CONNECTION_URL="${PREFECT_API_DATABASE_CONNECTION_URL:-sqlite+aiosqlite:///$PREFECT_HOME/prefect.db}"
export PREFECT_SERVER_ANALYTICS_ENABLED=false
export PREFECT_RESULTS_PERSIST_BY_DEFAULT=true
export PREFECT_LOCAL_STORAGE_PATH="${PREFECT_LOCAL_STORAGE_PATH:-$PREFECT_HOME/storage}"
# every thread of a flow run allocates from one malloc arena, as the vss CLI's ingest,
# build and synthesize do (vss_core/malloc.py): about as fast, 9-37 % less memory
export MALLOC_ARENA_MAX="${MALLOC_ARENA_MAX:-1}"
export VSS_POOL="${VSS_POOL:-vss-process}"
export VSS_CAPTURES="${VSS_CAPTURES:-$VSS_ROOT/work/inbox}"
export VSS_CORPUS="${VSS_CORPUS:-$VSS_ROOT/work/corpus.zarr}"
export VSS_CHECK_INTERVAL="${VSS_CHECK_INTERVAL:-600}"
export VSS_SCHEDULER="${VSS_SCHEDULER:-}"
export PATH="$VSS_ROOT/.venv/bin:$PATH"
unset _vss_root
