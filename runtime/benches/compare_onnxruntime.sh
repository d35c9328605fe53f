#!/usr/bin/env bash
# Times the same bundle's ONNX files in tract (through the engine's Network, release build)
# and in onnxruntime (PyPI), with the same thread count, back to back in one run: timings on
# these machines drift between runs minutes apart, so only a same-run comparison means much.
#
#   runtime/benches/compare_onnxruntime.sh [BUNDLE] [THREADS] [RUNS]
#
# Needs `pip install onnxruntime numpy` (a virtual environment under target/ is made if the
# current python lacks them).
set -euo pipefail
cd "$(dirname "$0")/../.."
bundle=$(realpath "${1:-configs/bundles/synth-base}")
threads=${2:-1}
runs=${3:-30}
python=python3
if ! $python -c "import onnxruntime, numpy" 2>/dev/null; then
    venv=target/onnxruntime-venv
    [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet onnxruntime numpy
    python="$venv/bin/python"
fi
cargo bench --locked --workspace --bench networks -- "$bundle" "$threads" "$runs"
$python runtime/benches/onnxruntime_time.py "$bundle" "$threads" "$runs"
