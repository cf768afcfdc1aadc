#!/usr/bin/env bash
# Print the path of a Python interpreter whose version is at least MAJOR.MINOR ($1, default 3.12)
# and, with a second argument "exact", exactly that version. Looks on PATH first, then pyenv.
set -u
want=${1:-3.12}
mode=${2:-atleast}
ok() {
  "$1" - "$want" "$mode" <<'PY' 2>/dev/null
import sys
want = tuple(int(p) for p in sys.argv[1].split("."))
have = sys.version_info[:2]
sys.exit(0 if (have == want if sys.argv[2] == "exact" else have >= want) else 1)
PY
}
candidates=()
for name in python3.14 python3.13 python3.12 python3.11 python3 python; do
  p=$(command -v "$name" 2>/dev/null) && candidates+=("$p")
done
root=${PYENV_ROOT:-$HOME/.pyenv}
for p in $(ls -d "$root"/versions/3.*/bin/python3 2>/dev/null | sort -rV); do candidates+=("$p"); done
for p in "${candidates[@]}"; do
  if ok "$p"; then echo "$p"; exit 0; fi
done
echo "find_python: no Python ${mode/atleast/>=} $want found on PATH or in $root/versions;" \
     "install one (e.g. 'pyenv install 3.12') or put it on PATH" >&2
exit 1
