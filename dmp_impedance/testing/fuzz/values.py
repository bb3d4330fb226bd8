"""Value pools of the fuzz campaign: extreme floats, bad names, random messages' raw values."""
from __future__ import annotations

import random
import time



LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
FUZZ = "fuzz"           # header.frame_id prefix of every fuzz message on a shared topic
NODES = ("fake_baxter", "stiffness_estimator", "emg_publisher", "impedance_bridge", "dmp_planner",
         "bag_recorder")
#: nodes with topic inputs whose logs must show rejections
REJECTING_NODES = ("fake_baxter", "stiffness_estimator", "impedance_bridge", "dmp_planner")

NAN, INF = float("nan"), float("inf")
BAD_FLOATS = [NAN, INF, -INF, 1e308, -1e308, 1.7976931348623157e308, 5e-324, -0.0, 1e12, -1e12, 1e30]
INT64_MAX, INT64_MIN = 2 ** 63 - 1, -(2 ** 63)


# =========================================================================== value pools
class Gen:
    """Random, extreme and malformed values (one seeded ``random.Random``)."""

    def __init__(self, rng: random.Random, files: dict[str, str]) -> None:
        self.r = rng
        self.files = files  # label -> path of prepared bad files
        self.stamp_prev = (0, 0)

    def chance(self, p: float) -> bool:
        return self.r.random() < p

    def float_(self, lo: float = -3.0, hi: float = 3.0, p_bad: float = 0.3) -> float:
        return self.r.choice(BAD_FLOATS) if self.chance(p_bad) else self.r.uniform(lo, hi)

    def floats(self, n: int, lo: float = -3.0, hi: float = 3.0) -> list[float]:
        mode = self.r.randrange(6)
        if mode == 0:      # all valid
            return [self.r.uniform(lo, hi) for _ in range(n)]
        if mode == 1:      # one bad element
            v = [self.r.uniform(lo, hi) for _ in range(n)]
            if n:
                v[self.r.randrange(n)] = self.r.choice(BAD_FLOATS)
            return v
        if mode == 2:      # all bad
            return [self.r.choice(BAD_FLOATS) for _ in range(n)]
        if mode == 3:      # huge finite, alternating signs (inf - inf = NaN traps)
            return [(1e308 if i % 2 else -1e308) * self.r.choice((1.0, -1.0)) for i in range(n)]
        if mode == 4:      # large but plausible-looking
            return [self.r.uniform(-1e6, 1e6) for _ in range(n)]
        return [self.float_(lo, hi) for _ in range(n)]

    def length(self, n: int) -> int:
        return self.r.choice([n, n, n, n, 0, max(0, n - 1), n + 1, self.r.randrange(0, 20), 1000])

    def names(self) -> list[str]:
        r = self.r
        k = r.randrange(12)
        if k <= 2:
            return list(LEFT)
        if k == 3:
            return r.sample(LEFT, 7)
        if k == 4:
            from dmp_impedance.nodes.fake_baxter import ALL_JOINTS
            return list(ALL_JOINTS)
        if k == 5:
            return r.sample(LEFT, r.randrange(1, 7))
        if k == 6:
            return LEFT + ["left_w3"]
        if k == 7:
            return ["bogus", "left_s9", "", " left_s0"] + LEFT[:3]
        if k == 8:
            return LEFT + [r.choice(LEFT)]          # duplicate
        if k == 9:
            return []
        if k == 10:
            return [f"j{i}" for i in range(500)]
        return [r.choice(["x" * 1000, "left_s0\u0142", "\t", "left_s0 ", "LEFT_S0"]) for _ in range(7)]

    def stamp(self) -> tuple[int, int]:
        r = self.r
        now = time.time_ns()
        k = r.randrange(10)
        if k <= 3:
            s = (now // 1_000_000_000, now % 1_000_000_000)
        elif k == 4:
            s = (0, 0)
        elif k == 5:
            s = (2 ** 31 - 1, 999_999_999)
        elif k == 6:
            s = (-(2 ** 31), 0)
        elif k == 7:
            s = (now // 1_000_000_000 + r.choice((-1000, 1000, -1, 10)), 0)
        elif k == 8:
            s = (now // 1_000_000_000, 2 ** 32 - 1)            # nanosec out of range
        else:
            s = self.stamp_prev                                  # duplicate / out of order
        self.stamp_prev = s
        return s

    def string(self) -> str:
        r = self.r
        return r.choice(["", "x" * 10000, "\u00fcn\u00efc\u00f6de", "*", "[", "../../etc/passwd",
                         "/nonexistent/dir/file.yaml", "/", "/dev/null", "/proc/self/mem",
                         self.files["bad_yaml"], self.files["evil_yaml"], self.files["dir"],
                         self.files["binary"], "a,b,,c", "0-1,2-3", "0-99", "1e400", "nan", "-1",
                         f"word{r.randrange(1000)}"])


