# Shared by scripts/demo and scripts/test: make .venv beside the checkout and install the
# project into it with the extras given as "$1" (e.g. "vision,dev"). pip's chatter goes to
# .venv/install.log and is shown only when the install fails.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
log="$venv/install.log"
if [ ! -x "$venv/bin/python" ]; then
    echo "setting up $venv (first run only)..." >&2
    python3 -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --upgrade pip >"$log" 2>&1 || { cat "$log" >&2; exit 1; }
fi
extras="${1:-}"
spec="$root"
[ -n "$extras" ] && spec="$root[$extras]"
if ! "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -e "$spec" >"$log" 2>&1; then
    cat "$log" >&2
    echo "error: installing $spec into $venv failed (log above, also in $log)" >&2
    exit 1
fi
