"""A real LSL outlet with a known, deterministic sEMG-shaped stream, for tests and benchmarks.

Run it as a child process with the venv's python::

    python -m dmp_impedance.testing.lsl_outlet --name test_emg --channels 4 --rate 2000 --duration 30

Sample ``k`` (0-based, counted from ``--start-index``) of channel ``c`` is :func:`value` ``(k, c)``
``= k * 16 + c`` by default (exact in float64 and, below 2**20 samples, in float32), so a
receiver can check every sample one for one and tell which sample it holds. With ``--signal
semg`` the values are a seeded synthetic sEMG (:class:`dmp_impedance.emg.sources.SyntheticEmg`)
driven by ``--profile`` instead; with ``--levels-from-stdin`` each line read on stdin (a number in
[0, 1]) sets the activation from then on: the test plays the subject of a live calibration.

Stamps (``--stamps``): ``grid`` gives sample ``k`` the explicit LSL stamp ``t0 + k / rate``
(``t0`` = ``pylsl.local_clock()`` at start, printed) and pushes it once that time has passed;
``now`` stamps the last sample of each push with ``local_clock()`` at the push and back-dates
the others by ``1 / rate`` (what a bridge without device clock does; the latency benchmark).
The first line on stdout is JSON ``{"ready": true, "t0": ..., "rate": ..., "start_index": ...}``;
the outlet stops by itself after ``--duration`` s (bounded), or on SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time

import numpy as np


def value(k: np.ndarray | int, c: np.ndarray | int) -> np.ndarray:
    """The ``index`` signal: sample ``k``, channel ``c``."""
    return np.asarray(k, dtype=np.float64) * 16.0 + np.asarray(c, dtype=np.float64)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--name", default="test_emg")
    ap.add_argument("--type", default="EMG")
    ap.add_argument("--source-id", default="test_emg_sid")
    ap.add_argument("--channels", type=int, default=4)
    ap.add_argument("--labels", default="", help="comma-separated channel labels (default: IN1..INn)")
    ap.add_argument("--unit", default="microvolts")
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--format", default="double64", choices=("double64", "float32", "int32", "int16"))
    ap.add_argument("--push", type=int, default=20, help="samples per push_chunk")
    ap.add_argument("--duration", type=float, default=30.0, help="stop after this many seconds")
    ap.add_argument("--start-index", type=int, default=0)
    ap.add_argument("--stamps", choices=("grid", "now"), default="grid")
    ap.add_argument("--signal", choices=("index", "semg"), default="index")
    ap.add_argument("--profile", default="0:0.0,100:0.0",
                    help="semg: activation breakpoints 'T:LEVEL,...' (s from start, level 0..1)")
    ap.add_argument("--amplitude", type=float, default=1.0, help="semg: amplitude at activation 1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--levels-from-stdin", action="store_true",
                    help="semg: each stdin line (0..1) sets the activation level from then on")
    ap.add_argument("--scope", default="machine")
    a = ap.parse_args(argv)

    from dmp_impedance.emg.lsl_source import configure

    configure(a.scope)
    import pylsl

    stop = {"now": False}

    def on_signal(_s: int, _f: object) -> None:
        stop["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    info = pylsl.StreamInfo(a.name, a.type, a.channels, a.rate, a.format, a.source_id)
    labels = [v.strip() for v in a.labels.split(",")] if a.labels else [f"IN{i + 1}" for i in range(a.channels)]
    chans = info.desc().append_child("channels")
    for lb in labels:
        ch = chans.append_child("channel")
        ch.append_child_value("label", lb)
        ch.append_child_value("unit", a.unit)
        ch.append_child_value("type", "EMG")
    info.desc().append_child_value("manufacturer", "dmp_impedance test outlet")
    gen = None
    if a.signal == "semg":
        from dmp_impedance.emg.sources import ActivationProfile, SyntheticConfig, SyntheticEmg

        pts = [p.split(":") for p in a.profile.split(",")]
        prof = ActivationProfile([float(t) for t, _ in pts], [float(v) for _, v in pts], loop=False)
        if a.levels_from_stdin:
            prof = ActivationProfile([0.0], [1.0])
        gen = SyntheticEmg(a.rate, a.channels, prof, SyntheticConfig(rest_amp=0.01 * a.amplitude,
                                                                     max_amp=a.amplitude), seed=a.seed)
        if a.levels_from_stdin:
            import threading

            gen.gains[:] = 0.0
            synth = gen

            def read_levels() -> None:
                for line in sys.stdin:
                    try:
                        synth.gains[:] = min(max(float(line), 0.0), 1.0)
                    except ValueError:
                        continue

            threading.Thread(target=read_levels, daemon=True).start()
    outlet = pylsl.StreamOutlet(info, chunk_size=a.push)   # after the generator: visible = streaming
    t0 = pylsl.local_clock()
    print(json.dumps({"ready": True, "t0": t0, "rate": a.rate, "start_index": a.start_index,
                      "name": a.name}), flush=True)
    k = 0
    chan = np.arange(a.channels)
    end = t0 + a.duration
    while not stop["now"]:
        due = t0 + (k + a.push) / a.rate          # the push's last sample is "acquired" then
        if due > end:
            break
        now = pylsl.local_clock()
        if due > now:
            time.sleep(due - now)
        idx = a.start_index + k + np.arange(a.push)
        x = gen.generate(a.push) if gen is not None else value(idx[:, None], chan[None, :])
        if a.stamps == "grid":
            ts = (t0 + (k + np.arange(a.push)) / a.rate).tolist()
        else:
            last = pylsl.local_clock()
            ts = (last - (a.push - 1 - np.arange(a.push)) / a.rate).tolist()
        outlet.push_chunk(x.tolist(), ts)
        k += a.push
    print(json.dumps({"pushed": k}), flush=True)
    del outlet
    return 0


if __name__ == "__main__":
    sys.exit(main())
