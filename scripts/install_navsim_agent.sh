#!/usr/bin/env bash
# Install ARTEMIS's NAVSIM agent (artemis.navsim_agent, onnxruntime and the SDK) into the Python
# environment that runs the NAVSIM devkit, leaving every package already there at its version.
#   scripts/install_navsim_agent.sh /path/to/navsim-env/bin/python
set -euo pipefail
py=${1:?usage: scripts/install_navsim_agent.sh PYTHON (the python of your navsim environment)}
cd "$(dirname "$0")/.."
"$py" -c "import navsim, nuplan" || { echo "$py cannot import navsim and nuplan" >&2; exit 2; }
constraints=$(mktemp)
trap 'rm -f "$constraints"' EXIT
# Pin what is installed (pip constraints take name==version lines only, no URLs).
"$py" -m pip freeze --exclude-editable | grep -v ' @ ' > "$constraints" || true
"$py" -m pip install -q -c "$constraints" -e '.[navsim]' -e clients/python
"$py" -c "import artemis.navsim_agent.agent, artemis_client; print('ARTEMIS agent ready in $py')"
