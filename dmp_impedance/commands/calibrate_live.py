"""`dmp-impedance calibrate --lsl NAME --out calib.yaml`: a guided live calibration from an LSL amplifier.

The protocol (durations are options): rest (``--rest-s``, default 5 s, arm relaxed), then
``--mvc-reps`` (3) maximal co-contractions of ``--mvc-s`` (5 s) each, separated by breaks of
``--break-s`` (30 s). Each phase is shown with a countdown and a progress bar (rich) or, when
stdout is not a terminal, as plain lines (``phase rest: relax ... 5.0 s``, then one line per
second and ``phase rest done``). Phases are counted in *samples* of the stream, not in wall
time, so the segments handed to :func:`dmp_impedance.emg.calibration.calibrate_levels` are exact.
The stream is resolved and read with :class:`dmp_impedance.emg.lsl_source.LslStream`, as
``emg_publisher source:=lsl`` does: use the same ``--lsl-channels`` / ``--channel-names`` as the
node so the calibration's channel names match the published stream's.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("live calibration from an LSL stream (instead of INPUT)")
    g.add_argument("--lsl", metavar="NAME", default=None,
                   help="LSL stream name to calibrate from ('' with --lsl-type or --lsl-source-id: any name)")
    g.add_argument("--lsl-type", default="EMG", help="LSL stream type to match (default %(default)s; '' = any)")
    g.add_argument("--lsl-source-id", default="", help="LSL source_id to match (default: any)")
    g.add_argument("--lsl-channels", default="", metavar="I,J,..|LABEL,..",
                   help="stream channels in output order, by 0-based index or by label (default: all)")
    g.add_argument("--lsl-scale", type=float, default=1.0, help="factor applied to every sample (default 1)")
    g.add_argument("--lsl-timeout", type=float, default=1.0, metavar="S",
                   help="LSL resolve / silence timeout (default %(default)s s)")
    g.add_argument("--lsl-scope", default="site", choices=("machine", "link", "site", "organization", "global"),
                   help="LSL discovery scope (default %(default)s)")
    g.add_argument("--connect-timeout", type=float, default=20.0, metavar="S",
                   help="give up when no stream is connected within S s (default %(default)s)")
    g.add_argument("--rest-s", type=float, default=5.0, metavar="S", help="rest phase (default %(default)s s)")
    g.add_argument("--mvc-s", type=float, default=5.0, metavar="S",
                   help="each maximal co-contraction (default %(default)s s)")
    g.add_argument("--mvc-reps", type=int, default=3, metavar="N", help="maximal co-contractions (default %(default)s)")
    g.add_argument("--break-s", type=float, default=30.0, metavar="S",
                   help="break between contractions (default %(default)s s)")
    g.add_argument("--save-recording", default=None, metavar="FILE.npz",
                   help="also write the raw recording (npz) for `dmp-impedance calibrate FILE`")


def protocol(rest_s: float, mvc_s: float, reps: int, break_s: float) -> list[tuple[str, str, float]]:
    """``(kind, instruction, seconds)`` phases: rest, then contractions separated by breaks."""
    phases = [("rest", "relax the arm completely", rest_s)]
    for i in range(reps):
        phases.append((f"contraction {i + 1}/{reps}", "co-contract as hard as you can (stiffen the arm)", mvc_s))
        if i < reps - 1 and break_s > 0:
            phases.append(("break", "relax", break_s))
    return phases


def _channels(text: str) -> tuple[list[int], list[str]]:
    items = [v.strip() for v in text.split(",") if v.strip()]
    if items and all(v.isdigit() for v in items):
        return [int(v) for v in items], []
    return [], items


class _Display:
    """Countdown and progress per phase: rich on a terminal, plain lines otherwise."""

    def __init__(self) -> None:
        from rich.console import Console

        self.console = Console()
        self.rich = self.console.is_terminal
        self.progress: Any = None
        self.task: Any = None
        self._last_line = math.inf

    def start(self, kind: str, instruction: str, seconds: float) -> None:
        if self.rich:
            from rich.progress import BarColumn, Progress, TextColumn

            self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                     TextColumn("{task.fields[left]:4.1f} s left"), console=self.console)
            self.progress.start()
            self.task = self.progress.add_task(f"{kind}: {instruction}", total=seconds, left=seconds)
        else:
            print(f"phase {kind}: {instruction} for {seconds:g} s", flush=True)
            self._last_line = math.ceil(seconds)

    def update(self, done_s: float, seconds: float) -> None:
        left = max(seconds - done_s, 0.0)
        if self.rich:
            self.progress.update(self.task, completed=min(done_s, seconds), left=left)
        elif math.ceil(left) < self._last_line and left > 0:
            self._last_line = math.ceil(left)
            print(f"  {self._last_line} s left", flush=True)

    def end(self, kind: str) -> None:
        if self.rich:
            self.progress.stop()
        else:
            print(f"phase {kind} done", flush=True)


def run_live(args: argparse.Namespace, filter_kwargs: dict[str, Any]) -> int:
    from pathlib import Path

    from dmp_impedance.cli import CliError
    from dmp_impedance.emg.calibration import calibrate_levels, rest_warnings
    from dmp_impedance.emg.lsl_source import LslStream
    from dmp_impedance.emg.sources import default_channel_names, save_recording

    if min(args.rest_s, args.mvc_s) <= 0 or args.mvc_reps < 1 or args.break_s < 0:
        raise CliError("--rest-s and --mvc-s must be > 0, --mvc-reps >= 1, --break-s >= 0")
    if args.rest_s <= args.skip or args.mvc_s <= args.skip:
        raise CliError(f"--rest-s and --mvc-s must be longer than --skip ({args.skip:g} s, the filter settling)")
    indices, labels = _channels(args.lsl_channels)
    try:
        stream = LslStream(name=args.lsl, type_=args.lsl_type, source_id=args.lsl_source_id,
                           timeout_s=args.lsl_timeout, chunk_size=20, channels=indices, labels=labels,
                           scale=args.lsl_scale, scope=args.lsl_scope)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    print(f"resolving LSL stream {stream.pred} ({stream.config_line}) ...", flush=True)
    deadline = time.monotonic() + args.connect_timeout
    while stream.state != "connected":
        stream.step(0.05)
        for state, message in stream.pop_events():
            print(message, file=sys.stderr if state != "connected" else sys.stdout, flush=True)
        if stream.state != "connected" and time.monotonic() > deadline:
            stream.close()
            raise CliError(f"no LSL stream matching {stream.pred} connected within {args.connect_timeout:g} s")
    lay = stream.layout
    assert lay is not None
    fs = lay.sample_rate_hz
    sel_labels = [lay.labels[i] for i in lay.selected]
    names = ([n.strip() for n in args.channel_names.split(",")] if args.channel_names else
             sel_labels if all(sel_labels) and len(set(sel_labels)) == len(sel_labels)
             else default_channel_names(len(lay.selected)))
    if len(names) != len(lay.selected):
        stream.close()
        raise CliError(f"--channel-names has {len(names)} names for {len(lay.selected)} channels")
    chunks: list[np.ndarray] = []
    got = 0
    segments: dict[str, list[tuple[float, float]]] = {"rest": [], "mvc": []}
    display = _Display()
    try:
        for kind, instruction, seconds in protocol(args.rest_s, args.mvc_s, args.mvc_reps, args.break_s):
            start, need = got, int(round(seconds * fs))
            display.start(kind, instruction, seconds)
            while got - start < need:
                for c in stream.step(0.05):
                    chunks.append(c.data)
                    got += c.data.shape[0]
                for state, message in stream.pop_events():
                    print(message, file=sys.stderr, flush=True)
                    if state != "connected":
                        raise CliError(f"the LSL stream was lost during the calibration ({message}); start again")
                display.update((got - start) / fs, seconds)
            display.end(kind)
            seg = (start / fs, (start + need) / fs)
            if kind == "rest":
                segments["rest"].append(seg)
            elif kind.startswith("contraction"):
                segments["mvc"].append(seg)
    finally:
        stream.close()
    data = np.vstack(chunks)
    calib = calibrate_levels(data, fs, names, rest=segments["rest"][0], mvc=segments["mvc"],
                             filter_kwargs=filter_kwargs, skip_s=args.skip, window_s=args.window,
                             source=f"lsl {stream.pred}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    calib.save(out)
    if args.save_recording:
        save_recording(args.save_recording, data, fs, names, units=lay.units[lay.selected[0]] or "units")
    print(f"{data.shape[0] / fs:.1f} s, {data.shape[1]} channels at {fs:g} Hz from LSL stream {lay.name}")
    for i, n in enumerate(calib.channel_names):
        print(f"  {n:>20s}: rest {calib.rest[i]:.5g}  max {calib.mvc[i]:.5g}  rest std {calib.rest_std[i]:.3g}")
    print(f"wrote {out}")
    problems = rest_warnings(calib)
    if problems:
        print("warning: the rest phase was no noise floor: " + "; ".join(problems), file=sys.stderr)
    return 0
