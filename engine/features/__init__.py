"""Causal audio features at 30 Hz (docs/features.md): the paper's pulse clarity and two sub-band fluxes
(paper.py), the beat tracker (beat.py), the quick onset and loudness features (quick.py), all run by one
event loop (stream.py) so that batch (`extract`) and stream (`FeatureStream`) are bitwise equal."""

from engine.contract import (ALL_FEATURE_NAMES, BEAT_FEATURE_NAMES, FEATURE_NAMES, FPS, HOP_SAMPLES,  # noqa: F401
                             QUICK_FEATURE_NAMES, SAMPLE_RATE)
from engine.features.paper import *  # noqa: F401,F403  the kernels and numbers the tests read as F.*
from engine.features.paper import VALID_FROM_J  # noqa: F401
from engine.features.stream import (FeatureStream, align_to_frames, extract, extract_all,  # noqa: F401
                                    feature_columns, warm_up)
