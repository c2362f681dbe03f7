"""The microphone capture program: one input device -> framed float32 blocks on stdout.

    python -m engine.capture --device DEV [--hostapi API] [--channels C] [--rate HZ] [--blocksize N]

engine/sources.py's MicSource runs this as a child process, so that PortAudio lives in a
process of its own: when a JACK server dies under an open client, PortAudio can neither close
the stream (Pa_CloseStream hangs) nor terminate (pa_jack.c asserts and aborts), and the only
way out is to kill the process that holds it. The engine kills this child and starts a new one
when the server is back.

Protocol, child -> parent on stdout:
    one JSON line: {"rate": HZ, "channels": C, "device": NAME}  or  {"error": MESSAGE}
    then messages: HEADER (uint32 frames, uint32 flags) + frames * C float32, little-endian
    flags bit 0: PortAudio reported an input overflow before this block
Parent -> child: stdin; end of file (the parent stopped or died) ends the capture.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import struct
import sys
import threading

HEADER = struct.Struct("<II")
FLAG_OVERFLOW = 1
CLOSE_WAIT_S = 0.5  # a stream whose server died never closes; exit without it after this


def find_device(sd, device, hostapi: str | None = None) -> int:
    """--device name (substring, case-insensitive) or index -> sounddevice input device index."""
    devices = sd.query_devices()
    apis = sd.query_hostapis()
    if device is None or device == "":
        idx = sd.default.device[0]
        if idx is None or idx < 0:
            raise ValueError("no default input device; name one with --device")
        return idx
    if isinstance(device, int) or str(device).isdigit():
        idx = int(device)
        if not 0 <= idx < len(devices) or devices[idx]["max_input_channels"] < 1:
            raise ValueError(f"--device {device}: no input device with that index")
        return idx
    name = str(device).lower()
    matches = [i for i, d in enumerate(devices) if d["max_input_channels"] > 0 and name in d["name"].lower()
               and (hostapi is None or hostapi.lower() in apis[d["hostapi"]]["name"].lower())]
    exact = [i for i in matches if devices[i]["name"].lower() == name]
    if exact:
        return exact[0]
    if not matches:
        where = f" on host API {hostapi!r}" if hostapi else ""
        raise ValueError(f"--device {device!r}: no input device by that name{where}")
    return matches[0]


def _say(out, obj) -> None:
    out.write((json.dumps(obj) + "\n").encode())
    out.flush()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m engine.capture")
    p.add_argument("--device", default=None)
    p.add_argument("--hostapi", default=None)
    p.add_argument("--channels", type=int, default=1)
    p.add_argument("--rate", type=int, default=0, help="0: the device's default rate")
    p.add_argument("--blocksize", type=int, default=0)
    args = p.parse_args(argv)
    out = sys.stdout.buffer
    try:
        import sounddevice as sd
        idx = find_device(sd, args.device, args.hostapi)
        info = sd.query_devices(idx)
        rate = args.rate or int(info["default_samplerate"])
        blocks: queue.SimpleQueue = queue.SimpleQueue()

        def callback(indata, frames, time_info, status):
            # PortAudio's thread: copy and hand over; the main thread does the (blocking) write
            blocks.put((FLAG_OVERFLOW if status.input_overflow else 0, bytes(indata)))

        stream = sd.InputStream(device=idx, channels=args.channels, samplerate=rate, dtype="float32",
                                blocksize=args.blocksize, callback=callback)
        stream.start()
    except Exception as exc:  # PortAudioError, ValueError from find_device, no PortAudio at all
        _say(out, {"error": str(exc).splitlines()[0] if str(exc) else type(exc).__name__})
        return 2
    _say(out, {"rate": rate, "channels": args.channels, "device": info["name"]})

    def watch_stdin():
        sys.stdin.buffer.read()  # returns at end of file
        blocks.put(None)

    threading.Thread(target=watch_stdin, daemon=True).start()
    frame_bytes = 4 * args.channels
    try:
        while True:
            item = blocks.get()
            if item is None:
                break
            flags, data = item
            out.write(HEADER.pack(len(data) // frame_bytes, flags) + data)
            out.flush()
    except (BrokenPipeError, OSError):
        pass  # the parent went away
    closer = threading.Thread(target=lambda: (stream.stop(), stream.close()), daemon=True)
    closer.start()
    closer.join(CLOSE_WAIT_S)
    os._exit(0)  # never Pa_Terminate after a dead JACK server: it aborts


if __name__ == "__main__":
    sys.exit(main())
