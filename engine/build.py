"""One way to assemble an Engine: the model, sampler, source, OSC out, control, prime(s), recorder.

`dancer run` (engine.run), `dancer demo`, `dancer generate` and `dancer bench` all build their
engine here, so a frame is made the same way in each; they differ only in what they pass.
"""

from __future__ import annotations

from engine.contract import OSC_PREFIX


def dancer_prefixes(prefix: str, dancers: int) -> list[str]:
    """The OSC prefix of each dancer: [prefix] for one, [prefix/0, prefix/1, ...] for several."""
    return [prefix] if dancers == 1 else [f"{prefix}/{i}" for i in range(dancers)]


def build_engine(model, *, source=None, seed: int = 0, mode: str = "generate", temperature: float = 1.0,
                 sigma_temperature: float = 1.0, prime=None, primes=None, dancers: int = 1,
                 osc_out=None, prefix: str = OSC_PREFIX, joints: bool = True, up: str = "z", units: str = "m",
                 control=None, recorder=None, prewarm_ms: float = 0.0, bone_lock: bool = True,
                 steer: bool = True, warm_up: bool = True):
    """-> engine.loop.Engine, primed (its source not started).

    model: a loaded engine.model.DancerModel (engine.model_files.load_model), or any object with its
    interface (the bench's PyTorch stand-in). source: engine.sources.Source or None (offline).
    seed: the sampler's seed (one stream per dancer). prime: (poses (T, 66) metres, features
    (T, F) raw or None) or None for the model's own; primes: engine.primes.load_primes() output
    for `/dancer/prime i`, or None. osc_out: [(host, port), ...] frame destinations, or None for
    no OSC; prefix/joints/up/units: the frame encoders' (engine.osc_out.FrameEncoder), one per
    dancer. control: engine.control.ControlPort or None. recorder: append(pose (66,), features
    (F,)) or None. bone_lock, steer: the bone lock and the body keeper (engine.steer), both on by
    default. warm_up: compile the numba kernels first, so the first frames are not late.
    """
    from engine.loop import Engine
    from engine.osc_out import FrameEncoder, OscSender
    from engine.sampler import MixtureSampler

    if warm_up:
        from engine import features, plausibility, sampler
        features.warm_up()
        sampler.warm_up()
        plausibility.warm_up()
    sender = encoders = None
    if osc_out is not None:
        sender = OscSender(list(osc_out))
        encoders = [FrameEncoder(prefix=p, joints=joints, up=up, units=units)
                    for p in dancer_prefixes(prefix, dancers)]
    engine = Engine(model, MixtureSampler(seed=seed, batch=dancers), source=source, sender=sender,
                    encoder=encoders, control=control, mode=mode, temperature=temperature,
                    sigma_temperature=sigma_temperature, prime=prime, recorder=recorder, dancers=dancers,
                    prewarm_ms=prewarm_ms, bone_lock=bone_lock, steer=steer)
    if primes:
        from engine.primes import PrimeBank
        engine.set_primes(PrimeBank(engine, primes))
    return engine
