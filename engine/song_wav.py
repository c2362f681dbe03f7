"""The music beside a BVH: take.bvh -> take.wav, starting at frame 0, so a timeline lines up.

Frame t of a generated or converted dance is the song at t / FPS s (engine.features.align_to_frames),
so the song itself, from its first sample, is the aligned track. A WAV song is copied byte for byte;
any other format is written as 16-bit PCM WAV at its own rate.
"""

from __future__ import annotations

import os
import shutil

from engine.files import atomic_output, beside


def write_song_beside(bvh_path: str, song_path: str, audio=None, sample_rate: int | None = None) -> str:
    """Write the song as bvh_path's WAV (atomically). audio (N,) or (N, C) and its rate, when already
    loaded, spare re-reading a non-WAV song. -> the WAV's path (the song itself when it already is it)."""
    out = beside(bvh_path, ".wav")
    if os.path.exists(out) and os.path.samefile(out, song_path):
        return out  # the song already lies beside the BVH under that name
    with atomic_output(out) as tmp:
        if song_path.lower().endswith(".wav"):
            shutil.copyfile(song_path, tmp)
        else:
            from engine.audio_io import load_audio, write_wav
            if audio is None:
                audio, sample_rate = load_audio(song_path)
            write_wav(tmp, audio, sample_rate)
    return out
