#!/usr/bin/env bash
# Set up dancer on a fresh Debian machine: Debian packages when missing, a .venv, the package.
#   scripts/setup.sh            the live engine only (no torch)
#   scripts/setup.sh --dev      plus training (torch==2.13.0, onnx) and the test tools
set -euo pipefail
cd "$(dirname "$0")/.."
extras=""
[ "${1:-}" = "--dev" ] && extras="[train,dev]"

# Real peers and the JACK dummy microphone (docs/performance-notes.md, "Real peers").
need_apt=()
command -v oscdump >/dev/null || need_apt+=(liblo-tools)
command -v pd >/dev/null || need_apt+=(puredata-core)
command -v jackd >/dev/null || need_apt+=(jackd2)
command -v sox >/dev/null || need_apt+=(sox)
command -v aplay >/dev/null || need_apt+=(alsa-utils)
[ -e /usr/lib/x86_64-linux-gnu/alsa-lib/libasound_module_pcm_jack.so ] || ls /usr/lib/*/alsa-lib/libasound_module_pcm_jack.so >/dev/null 2>&1 || need_apt+=(libasound2-plugins)
ldconfig -p | grep -q libportaudio.so.2 || need_apt+=(libportaudio2)
if [ -n "$extras" ] && ! command -v chromium >/dev/null; then need_apt+=(chromium); fi
if [ ${#need_apt[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "setup: apt-get install ${need_apt[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
    else
        echo "setup: missing Debian packages (install them as root): ${need_apt[*]}" >&2
    fi
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
if [ -n "$extras" ]; then
    # Exactly this version: it is the CPU build; anything else pulls a multi-GB CUDA build.
    .venv/bin/python -m pip install -q "torch==2.13.0"
fi
.venv/bin/python -m pip install -q -e ".$extras"
# Compile and cache the numba kernels once, so the first frame of the first run is not slow.
.venv/bin/python -c "import engine.features as f; f.warm_up()" 2>/dev/null || true
