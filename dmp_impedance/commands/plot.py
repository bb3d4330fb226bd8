"""``dmp-impedance plot BAG --animate trial.gif``: a recorded trial or demonstration as a GIF.

The frames come from the bag's ``/robot/markers`` (fake_baxter's arm view: links, knife, block and
cut, contact force, stiffness ellipsoid; docs/FAKE_BAXTER.md#markers), or, in a bag without
them, from its ``/robot/joint_states`` through the arm model's FK (links and knife only). Side
view x-z of the base frame, plus the stiffness indicator p (plan or sEMG), the s1 joint stiffness
and the contact force / cut depth over time when the bag has them. ``--max-frames`` frames evenly
spread over the bag (all if it has fewer), ``--fps`` frames per second, ``--size`` in pixels.
Reading needs no rclpy (rosbags' Jazzy type store).
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

_SIDE_TOPICS = ("/dmp/stiffness_indicator", "/stiffness/indicator", "/dmp/stiffness", "/stiffness/joint",
                "/task/state")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="draw a recorded bag (--animate GIF: the arm, block, knife, force)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", type=Path, help="bag directory (or .mcap file) recorded by bag_recorder / the demo")
    p.add_argument("--animate", type=Path, required=True, metavar="GIF", help="write an animated GIF here")
    p.add_argument("--max-frames", type=int, default=60, metavar="N",
                   help="at most N frames, evenly spread over the bag (60)")
    p.add_argument("--fps", type=int, default=10, help="frames per second of the GIF (10)")
    p.add_argument("--size", default="640x360", metavar="WxH", help="GIF size in pixels (640x360)")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="skip the first S seconds (0)")
    p.set_defaults(func=run)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must be WxH in pixels, got {text!r}") from None
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        raise ValueError(f"--size {text}: each side must be 64..4096 pixels")
    return w, h


def _stamp(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def shape_of(m: Any) -> Any:
    """A decoded visualization_msgs/Marker (rosbags object) as a :class:`markers.Shape`."""
    from dmp_impedance.robot.markers import Shape

    p, o, s, c = m.pose.position, m.pose.orientation, m.scale, m.color
    pts = np.array([[q.x, q.y, q.z] for q in m.points]) if len(m.points) else np.zeros((0, 3))
    return Shape(m.ns, int(m.type), np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]),
                 np.array([s.x, s.y, s.z]), (c.r, c.g, c.b, c.a), pts, visible=int(m.action) == 0, text=m.text)


def load_movie(bag: Path, max_frames: int, start: float = 0.0) -> Any:
    """The frames and side-panel signals of ``bag`` (see the module docstring)."""
    from dmp_impedance.bags.reader import read_messages
    from dmp_impedance.experiment.animation import Movie, Series
    from dmp_impedance.robot.baxter import LeftArm
    from dmp_impedance.robot.markers import arm_scene
    from dmp_impedance import topics
    from dmp_impedance.wire.msgdefs import jazzy_typestore

    ts = jazzy_typestore()
    wanted = {topics.ROBOT_MARKERS, topics.JOINT_STATES, *_SIDE_TOPICS}
    decoded: dict[str, list[Any]] = {}
    raw_js: list[tuple[str, bytes]] = []
    for topic, type_name, _t, data in read_messages(bag, wanted):
        if topic == topics.JOINT_STATES:
            raw_js.append((type_name, data))       # decoded only if there are no markers
            continue
        decoded.setdefault(topic, []).append(ts.deserialize_cdr(data, type_name))
    arrays = [a for a in decoded.get(topics.ROBOT_MARKERS, []) if a.markers]
    if arrays:
        t_all = np.array([_stamp(a.markers[0]) for a in arrays])
        source = "markers"
    elif raw_js:
        arrays = [ts.deserialize_cdr(d, tn) for tn, d in raw_js]
        t_all = np.array([_stamp(m) for m in arrays])
        source = "joint_states"
    else:
        raise ValueError(f"{bag}: no {topics.ROBOT_MARKERS} and no {topics.JOINT_STATES} to animate")
    t0 = float(t_all[0])
    keep = np.flatnonzero(t_all - t0 >= start)
    if not len(keep):
        raise ValueError(f"{bag}: nothing after --start {start} s (the bag lasts {t_all[-1] - t0:.2f} s)")
    n = min(max_frames, len(keep))
    idx = keep[np.unique(np.round(np.linspace(0, len(keep) - 1, n)).astype(int))]
    if source == "markers":
        scenes = [[shape_of(m) for m in arrays[i].markers] for i in idx]
    else:
        arm = LeftArm()
        scenes = []
        for i in idx:
            names = list(arrays[i].name)
            q = np.array([arrays[i].position[names.index(j)] for j in topics.LEFT_JOINT_NAMES])
            scenes.append(arm_scene(arm, q))
    panels: list[list[Series]] = []

    def series(topic: str, col: int, label: str, color: str, scale: float = 1.0) -> Series | None:
        msgs = [m for m in decoded.get(topic, []) if len(m.position) > col]
        if not msgs:
            return None
        return Series(label, np.array([_stamp(m) for m in msgs]) - t0,
                      scale * np.array([m.position[col] for m in msgs]), color)

    from dmp_impedance.robot.task import STATE_FIELDS

    p = series("/dmp/stiffness_indicator", 0, "p (plan)", "C0") or series("/stiffness/indicator", 0, "p", "C0")
    k = series("/dmp/stiffness", 1, "K s1 [N m/rad]", "C1") or series("/stiffness/joint", 1, "K s1 [N m/rad]", "C1")
    fz = series("/task/state", STATE_FIELDS.index("force_z"), "Fz [N]", "C2")
    depth = series("/task/state", STATE_FIELDS.index("depth"), "depth [mm]", "C3", 1000.0)
    for group in ([p], [k], [fz, depth]):
        got = [s for s in group if s is not None]
        if got:
            panels.append(got)
    return Movie(t_all[idx] - t0, scenes, panels, title=f"{bag.name} ({source})")


def run(args: argparse.Namespace) -> int:
    from dmp_impedance.bags.errors import BagError
    from dmp_impedance.cli import CliError
    from dmp_impedance.experiment.animation import render_gif

    if args.max_frames < 1:
        raise CliError("--max-frames must be >= 1")
    if not 1 <= args.fps <= 50:
        raise CliError("--fps must be 1..50")
    size = _size(args.size)
    try:
        movie = load_movie(args.bag, args.max_frames, args.start)
    except BagError as exc:
        raise CliError(str(exc)) from None
    out = render_gif(movie, args.animate, fps=args.fps, size=size)
    print(f"{out}: {len(movie.scenes)} frames, {out.stat().st_size / 1024:.0f} KiB")
    return 0
