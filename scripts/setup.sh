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
# The beat corpus (export/corpus, docs/corpus.md): MIDI rendered with the GM soundfont, babble spoken by espeak-ng.
command -v fluidsynth >/dev/null || need_apt+=(fluidsynth)
[ -e /usr/share/sounds/sf2/FluidR3_GM.sf2 ] || need_apt+=(fluid-soundfont-gm)
command -v espeak-ng >/dev/null || need_apt+=(espeak-ng)
if [ -n "$extras" ] && ! command -v chromium >/dev/null; then need_apt+=(chromium); fi
# Blender's own BVH importer reads what `dancer generate/convert/run --record X.bvh` write (tests/system/test_bvh_blender.py).
if [ -n "$extras" ] && ! command -v blender >/dev/null; then need_apt+=(blender); fi
apt_installed=() apt_missing=() apt_why=""
if [ ${#need_apt[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "setup: apt-get install ${need_apt[*]}"
        apt-get update -qq || true
        # all at once; if that fails (one package unavailable), one by one, so the others still come
        if DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null; then
            apt_installed=("${need_apt[@]}")
        else
            for pkg in "${need_apt[@]}"; do
                if DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$pkg" >/dev/null 2>&1; then
                    apt_installed+=("$pkg")
                else
                    apt_missing+=("$pkg")
                fi
            done
            apt_why=" (apt-get install failed)"
        fi
    else
        apt_missing=("${need_apt[@]}")
        apt_why=" (not root or no apt-get: install them as root)"
    fi
fi
# One line each, as root or not: what was installed, and what is still missing.
echo "setup: Debian packages installed: ${apt_installed[*]:-none}"
if [ ${#apt_missing[@]} -gt 0 ]; then
    echo "setup: Debian packages NOT installed${apt_why}: ${apt_missing[*]}" >&2
    case "${CI:-}" in
        true|TRUE|True|1|yes)  # CI must run every real peer: a missing one is a failure here, not a skip later
            echo "setup: CI=true: failing, the tests need these packages" >&2
            exit 1 ;;
    esac
else
    echo "setup: Debian packages NOT installed: none"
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
