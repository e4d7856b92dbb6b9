# Sourced by the deploy scripts: build or refresh .venv at the repository root.
# A stamp records the pyproject.toml it was built from, so a changed dependency list
# triggers a reinstall instead of a confusing import error.
repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$repo_root/.venv"
stamp="$venv/.curiosity-swarm-stamp"
want="$(sha256sum "$repo_root/pyproject.toml" | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "[deploy] building $venv (first run or pyproject.toml changed)..." >&2
    python3 -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --upgrade pip >&2
    "$venv/bin/python" -m pip install --quiet -e "$repo_root[dev]" >&2
    echo "$want" > "$stamp"
fi
# Keep Rerun's CLI from writing analytics config into the user's home.
export XDG_CONFIG_HOME="${XDG_CONFIG_HOME:-$repo_root/.rerun-home/config}"
export XDG_DATA_HOME="${XDG_DATA_HOME:-$repo_root/.rerun-home/data}"
PY="$venv/bin/python"
