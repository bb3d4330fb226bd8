"""`dmp-impedance calibrate INPUT --out calib.yaml`: sEMG rest / maximal co-contraction levels.

INPUT is a bag (directory or ``.mcap``) holding the raw stream (``/emg/raw`` Image 64FC1 chunks
and the latched ``/emg/raw/info``), or a recording file (``.npz``, ``.npy``, ``.csv``; see
:func:`dmp_impedance.emg.sources.load_recording`). The recording needs a relaxed rest segment and
one or more maximal co-contraction segments; give their times (s from the first sample) with
``--rest T0:T1`` and ``--mvc T0:T1`` (repeatable) or let them be detected. The envelope
settings come from the estimator's parameter file (``config/stiffness_estimator.yaml`` by
default, ``--params-file`` to choose another) so the levels match what the estimator computes.
The levels are computed by the pure function :func:`dmp_impedance.emg.calibration.calibrate_levels`.

``--lsl NAME`` instead of INPUT runs a guided live calibration from an amplifier's LSL stream
(rest, then maximal co-contractions with breaks, with a countdown; see
:mod:`dmp_impedance.commands.calibrate_live`).
"""
from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

import sys

import numpy as np
import yaml

DEFAULT_TOPIC = "/emg/raw"

#: envelope settings and their defaults (the estimator's parameters of the same names)
FILTER_DEFAULTS: dict[str, Any] = {
    "band_low_hz": 20.0, "band_high_hz": 450.0, "bp_order": 4, "notch_hz": 50.0, "notch_q": 30.0,
    "notch_harmonics": 1, "ma_ms": 50.0, "lp_hz": 2.0, "lp_order": 2,
}


def _segment(text: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a segment T0:T1 in seconds") from None
    if not (0 <= a < b):
        raise argparse.ArgumentTypeError(f"segment '{text}' needs 0 <= T0 < T1")
    return a, b


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "calibrate", help="compute sEMG rest / maximal co-contraction levels for the stiffness estimator",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="INPUT", nargs="?", default=None,
                   help="bag directory / .mcap, or a .npz/.npy/.csv recording (or --lsl NAME)")
    p.add_argument("--out", "-o", required=True, help="calibration YAML to write")
    p.add_argument("--topic", default=DEFAULT_TOPIC, help="raw sEMG topic in a bag (default %(default)s)")
    p.add_argument("--rest", type=_segment, default=None, metavar="T0:T1",
                   help="rest segment, s from the first sample (default: detected)")
    p.add_argument("--mvc", type=_segment, action="append", default=None, metavar="T0:T1",
                   help="maximal co-contraction segment (repeatable; default: detected)")
    p.add_argument("--sample-rate", type=float, default=None, metavar="HZ",
                   help="sample rate of a .npy recording (or a bag without /info)")
    p.add_argument("--channel-names", default=None, metavar="A,B,..",
                   help="channel names of a .npy recording (or a bag without /info)")
    p.add_argument("--params-file", default=None,
                   help="stiffness_estimator parameter file with the envelope settings "
                        "(default: the package's config/stiffness_estimator.yaml)")
    p.add_argument("--skip", type=float, default=0.5, metavar="S",
                   help="ignore the first S seconds of every segment (filter settling, default %(default)s)")
    p.add_argument("--window", type=float, default=0.5, metavar="S",
                   help="running-mean window for the maximal level (default %(default)s s)")
    from dmp_impedance.commands.calibrate_live import add_arguments

    add_arguments(p)
    p.set_defaults(func=run)


def filter_settings(params_file: str | None) -> dict[str, Any]:
    """Envelope settings from a stiffness_estimator parameter file (missing keys: defaults)."""
    from dmp_impedance.cli import CliError
    from dmp_impedance.resources import config_path

    path = Path(params_file) if params_file else config_path("stiffness_estimator.yaml")
    settings = dict(FILTER_DEFAULTS)
    if not path.exists():
        if params_file:
            raise CliError(f"parameter file {path} not found")
        return settings
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as exc:
        raise CliError(f"{path}: not valid YAML ({exc})") from None
    params: dict[str, Any] = {}
    if isinstance(doc, dict):
        for key, node in doc.items():
            if isinstance(node, dict) and isinstance(node.get("ros__parameters"), dict) and \
                    key.strip("/").split("/")[-1] in ("stiffness_estimator", "**"):
                params.update(node["ros__parameters"])
    for key in settings:
        if key in params:
            settings[key] = type(FILTER_DEFAULTS[key])(params[key])
    return settings


def envelope_kwargs(fset: dict[str, Any]) -> dict[str, Any]:
    """EnvelopeFilter keyword arguments from :func:`filter_settings`."""
    return {"band": (fset["band_low_hz"], fset["band_high_hz"]), "bp_order": fset["bp_order"],
            "notch_hz": fset["notch_hz"], "notch_q": fset["notch_q"], "notch_harmonics": fset["notch_harmonics"],
            "ma_ms": fset["ma_ms"], "lp_hz": fset["lp_hz"], "lp_order": fset["lp_order"]}


def read_bag_stream(path: str, topic: str = DEFAULT_TOPIC) -> tuple[np.ndarray, float | None, list[str] | None]:
    """Raw sEMG samples (N, n_ch) of ``topic`` in a bag, ordered by stamp, duplicates dropped.

    Returns ``(data, sample_rate_hz or None, channel_names or None)`` (rate and names from the
    latched ``<topic>/info`` when it was recorded).
    """
    from rclpy.serialization import deserialize_message
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import Image

    from dmp_impedance.bags.reader import read_messages
    from dmp_impedance.nodes.emg_msgs import StreamInfo, image_layout_error, image_to_chunk, stamp_ns

    chunks: dict[int, np.ndarray] = {}
    info: StreamInfo | None = None
    width = None
    bad = 0
    for t, type_name, _, data in read_messages(path, topics=[topic, topic + "/info"]):
        if t == topic + "/info" and type_name.endswith("DiagnosticStatus"):
            with contextlib.suppress(ValueError):
                info = StreamInfo.from_msg(deserialize_message(data, DiagnosticStatus))
        elif t == topic and type_name.endswith("Image"):
            msg = deserialize_message(data, Image)
            if image_layout_error(msg, width) is not None:
                bad += 1
                continue
            width = msg.width
            chunks.setdefault(stamp_ns(msg.header.stamp), image_to_chunk(msg).copy())
    if not chunks:
        raise ValueError(f"{path}: no valid sEMG chunks on {topic}")
    arr = np.vstack([chunks[k] for k in sorted(chunks)])
    return arr, (info.sample_rate_hz if info else None), (info.channel_names if info else None)


def run(args: argparse.Namespace) -> int:
    from dmp_impedance.cli import CliError
    from dmp_impedance.emg.calibration import calibrate_levels, rest_warnings   # scipy: only when run
    from dmp_impedance.emg.sources import load_recording

    if args.lsl is not None:
        if args.input is not None:
            raise CliError("give a recording INPUT or --lsl NAME, not both")
        from dmp_impedance.commands.calibrate_live import run_live

        return run_live(args, envelope_kwargs(filter_settings(args.params_file)))
    if args.input is None:
        raise CliError("give a recording INPUT (bag, .npz/.npy/.csv) or --lsl NAME for a live calibration")
    src = Path(args.input)
    if not src.exists():
        raise CliError(f"{src} not found")
    names_arg = [n.strip() for n in args.channel_names.split(",")] if args.channel_names else None
    if src.is_dir() or src.suffix.lower() == ".mcap":
        try:
            from dmp_impedance.bags.errors import BagError
        except ImportError:  # pragma: no cover
            BagError = ValueError  # type: ignore[misc,assignment]
        try:
            data, fs, names = read_bag_stream(str(src), args.topic)
        except BagError as exc:
            raise CliError(str(exc)) from None
        fs = fs or args.sample_rate
        names = names or names_arg
        if not fs:
            raise CliError(f"{src}: no {args.topic}/info in the bag; give --sample-rate")
    else:
        rec = load_recording(src, fs=args.sample_rate, channel_names=names_arg)
        data, fs, names = rec.data, rec.fs, rec.channel_names
    fkw = envelope_kwargs(filter_settings(args.params_file))
    calib = calibrate_levels(data, fs, names, rest=args.rest, mvc=args.mvc, filter_kwargs=fkw,
                             skip_s=args.skip, window_s=args.window, source=str(src))
    out = Path(args.out)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    calib.save(out)
    seg = calib.segments
    print(f"{data.shape[0] / fs:.1f} s, {data.shape[1]} channels at {fs:g} Hz; rest {seg['rest'][0]:.2f}-"
          f"{seg['rest'][1]:.2f} s, maximal " + ", ".join(f"{a:.2f}-{b:.2f}" for a, b in seg["mvc"]) +
          f" s ({'detected' if seg['detected'] else 'given'})")
    for i, n in enumerate(calib.channel_names):
        print(f"  {n:>20s}: rest {calib.rest[i]:.5g}  max {calib.mvc[i]:.5g}  rest std {calib.rest_std[i]:.3g}")
    print(f"wrote {out}")
    problems = rest_warnings(calib)
    if problems:
        print("warning: no true rest segment in this recording? " + "; ".join(problems) + ". Record 3-5 s "
              "with the arm relaxed, or give the rest segment with --rest START:END", file=sys.stderr)
    return 0
