"""`dancer run --record TAKE.bvh`: the emitted poses as a BVH, the audio the features heard as TAKE.wav.

TAKE.bvh is on the model's skeleton (DancerModel.bone_lengths, the lengths the bone lock keeps),
Y up, centimetres (engine/bvh.py); TAKE.features.npy holds the features each frame used (as the
.npy recording). TAKE.wav holds the audio source's blocks as its feature stream received them, at
the source's rate and channel count, starting at frame 0: the block read at frame 0 is audio from
before it (what a microphone captured while the engine started) and is left out, and so is audio
heard while paused (no frame goes out then). Clock overruns skip frames but not audio, so after
one the motion runs short of the music by the skipped frames (the status log counts overruns).
All three files are rewritten in place once a second (engine.recorder.RECORD_FLUSH_S) after their
data is on disk: readable whole after SIGKILL, at most a second behind.
"""

from __future__ import annotations

from engine.bvh import BvhAppender
from engine.files import beside
from engine.recorder import NpyAppender, Recorder
from engine.wav_appender import WavAppender


class AudioTap:
    """Stands in for a source's feature stream: every block pushed goes on to the stream and,
    from frame 1 on and unless paused, into the WAV."""

    def __init__(self, stream, wav: WavAppender, engine):
        self._stream, self._wav, self._engine = stream, wav, engine

    def push(self, block):
        if self._engine.frame > 0 and not self._engine.paused:
            self._wav.append(block)
        return self._stream.push(block)

    def __getattr__(self, name):  # everything else is the stream's (beat_now, names, ...)
        return getattr(self._stream, name)


class BvhRecorder(Recorder):
    """engine.recorder.Recorder writing TAKE.bvh, TAKE.features.npy and, with an audio source, TAKE.wav."""

    def __init__(self, path: str, engine):
        self.path = path
        poses = BvhAppender(path, engine.model.bone_lengths)
        feats = NpyAppender(beside(path, ".features.npy"), (int(engine.model.n_features),))
        self.wav = None
        source = engine.source
        if source is not None and getattr(source, "kind", None) == "audio" and source.feature_stream is not None:
            self.wav = WavAppender(beside(path, ".wav"), source.sample_rate, source.channels)
            source.feature_stream = AudioTap(source.feature_stream, self.wav, engine)
        self._start(poses, feats, *([self.wav] if self.wav is not None else []))
