"""Stiffness indicator p -> joint stiffness K: the one mapping shared by every node (no rclpy).

The mapping's numbers live in ONE file, ``config/stiffness_mapping.yaml``, read through
:func:`load_mapping` by the stiffness estimator (live sEMG), the DMP planner (learned indicator
profiles) and the impedance bridge. Equations, per joint ``j``:

* normalised indicator   ``p_hat = clip((p - p_min) / (p_max - p_min), 0, 1)``
* ``form: linear``       ``s = p_hat``
* ``form: tanh``         ``s = tanh(b * p_hat / 2) / tanh(b / 2)``   (saturating; ``s(0)=0, s(1)=1``;
  ``tanh(b p/2) = (1 - e^{-b p}) / (1 + e^{-b p})``, the tele-impedance form, normalised so that
  the limits are exact)
* stiffness              ``K_j = K_min_j + (K_max_j - K_min_j) * s``        [N*m/rad]
* ``form: exponential``  ``K_j = K_min_j (K_max_j / K_min_j)^p_hat = K_min_j exp(p_hat ln(K_max_j / K_min_j))``
  (needs ``K_min_j > 0``): equal steps of the indicator multiply the stiffness by equal factors,
  so the span of one decade of stiffness is spread evenly over the indicator; it has no shape
  parameter of its own (the rate is set by the bounds). Per joint this is the linear form with
  ``s_j = (r_j^p_hat - 1) / (r_j - 1)``, ``r_j = K_max_j / K_min_j``.
* rate limit             ``|K_j[n] - K_j[n-1]| <= max_rate_j * dt``          [N*m/rad/s]
* safe fallback          ``K_safe_j`` (stale stream / fault), approached with the first-order
  time constant ``safe_tau_s`` and the same rate limit.

Every output is clamped to ``[K_min_j, K_max_j]``; ``K_safe`` must lie inside those bounds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import numpy.typing as npt
import yaml

from dmp_impedance.suggest import closest_hint

MAPPING_FILE = "stiffness_mapping.yaml"
MAPPING_VERSION = 1
FORMS = ("linear", "tanh", "exponential")


def _vec(value: npt.ArrayLike, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"stiffness mapping: '{name}' needs {n} values (one per joint), got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"stiffness mapping: '{name}' must be finite")
    return arr


@dataclass(frozen=True)
class StiffnessMapping:
    """Indicator -> joint stiffness map with limits, rate limit and safe value (see module doc).

    Arrays have one entry per joint in ``joint_names`` order. Units: stiffness N*m/rad,
    ``max_rate`` N*m/rad/s, ``safe_tau_s`` s; ``p`` is unit-free.
    """

    joint_names: tuple[str, ...]
    k_min: np.ndarray
    k_max: np.ndarray
    form: str = "linear"
    tanh_b: float = 3.0
    p_min: float = 0.0
    p_max: float = 1.0
    max_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    k_safe: np.ndarray = field(default_factory=lambda: np.zeros(0))
    safe_tau_s: float = 0.5
    units: str = "N*m/rad"
    source: str = ""
    _log_ratio: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if n == 0:
            raise ValueError("stiffness mapping: 'joint_names' is empty")
        if len(set(self.joint_names)) != n:
            raise ValueError("stiffness mapping: duplicate joint names")
        k_min = _vec(self.k_min, n, "k_min")
        k_max = _vec(self.k_max, n, "k_max")
        if np.any(k_min < 0):
            raise ValueError("stiffness mapping: 'k_min' must be >= 0")
        if np.any(k_max < k_min):
            raise ValueError("stiffness mapping: 'k_max' must be >= 'k_min' for every joint")
        rate = self.max_rate if np.size(self.max_rate) else 2.0 * (k_max - k_min)
        rate = _vec(rate, n, "max_rate")
        if np.any(rate <= 0):
            raise ValueError("stiffness mapping: 'max_rate' must be > 0")
        safe = _vec(self.k_safe if np.size(self.k_safe) else k_min, n, "k_safe")
        if np.any(safe < k_min) or np.any(safe > k_max):
            raise ValueError("stiffness mapping: 'k_safe' must lie within [k_min, k_max]")
        if self.form not in FORMS:
            raise ValueError(f"stiffness mapping: 'form' must be one of {', '.join(FORMS)}, got '{self.form}'")
        if self.form == "exponential" and np.any(k_min <= 0):
            raise ValueError("stiffness mapping: form 'exponential' needs 'k_min' > 0 for every joint")
        if not (math.isfinite(self.tanh_b) and self.tanh_b > 0):
            raise ValueError("stiffness mapping: 'tanh_b' must be > 0")
        if not (math.isfinite(self.p_min) and math.isfinite(self.p_max) and self.p_max > self.p_min):
            raise ValueError("stiffness mapping: need finite p_min < p_max")
        if not (math.isfinite(self.safe_tau_s) and self.safe_tau_s > 0):
            raise ValueError("stiffness mapping: 'safe_tau_s' must be > 0")
        log_ratio = np.log(k_max / k_min) if self.form == "exponential" else np.zeros(n)
        for name, arr in (("k_min", k_min), ("k_max", k_max), ("max_rate", rate), ("k_safe", safe),
                          ("_log_ratio", log_ratio)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))

    # ------------------------------------------------------------------ properties
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    # ------------------------------------------------------------------ equations
    def normalised(self, p: npt.ArrayLike) -> np.ndarray:
        """``p_hat = clip((p - p_min) / (p_max - p_min), 0, 1)``; NaN maps to 0."""
        p = np.asarray(p, dtype=float)
        ph = np.clip((p - self.p_min) / (self.p_max - self.p_min), 0.0, 1.0)
        return np.where(np.isfinite(ph), ph, 0.0)

    def shape(self, p: npt.ArrayLike) -> np.ndarray:
        """Shape function ``s(p) in [0, 1]``: shape S for linear/tanh, S + (n_joints,) for exponential."""
        ph = self.normalised(p)
        if self.form == "tanh":
            return np.tanh(0.5 * self.tanh_b * ph) / math.tanh(0.5 * self.tanh_b)
        if self.form == "exponential":
            r = np.exp(self._log_ratio)
            span = np.where(r > 1.0, r - 1.0, 1.0)
            return np.where(r > 1.0, (np.exp(ph[..., None] * self._log_ratio) - 1.0) / span, ph[..., None])
        return ph

    def stiffness(self, p: npt.ArrayLike) -> np.ndarray:
        """Joint stiffness for indicator ``p`` (scalar or array of shape S) -> shape S + (n_joints,)."""
        if self.form == "exponential":
            k = self.k_min * np.exp(self.normalised(p)[..., None] * self._log_ratio)
        else:
            k = self.k_min + (self.k_max - self.k_min) * self.shape(p)[..., None]
        return np.clip(k, self.k_min, self.k_max)

    def stiffness_scalar(self, p: float) -> np.ndarray:
        """Fast path of :meth:`stiffness` for one float ``p`` -> (n_joints,)."""
        ph = (float(p) - self.p_min) / (self.p_max - self.p_min)
        ph = 0.0 if not ph > 0.0 else (1.0 if ph > 1.0 else ph)  # NaN -> 0
        if self.form == "exponential":
            return np.minimum(self.k_min * np.exp(ph * self._log_ratio), self.k_max)
        s = math.tanh(0.5 * self.tanh_b * ph) / math.tanh(0.5 * self.tanh_b) if self.form == "tanh" else ph
        return np.minimum(self.k_min + (self.k_max - self.k_min) * s, self.k_max)

    def indicator(self, k: npt.ArrayLike) -> np.ndarray:
        """Inverse map: per-joint stiffness (..., n_joints) -> indicator p (..., n_joints).

        Joints whose range is zero give ``p_min``.
        """
        k = np.asarray(k, dtype=float)
        span = self.k_max - self.k_min
        if self.form == "exponential":
            kk = np.clip(k, self.k_min, self.k_max)
            s = np.divide(np.log(kk / self.k_min), self._log_ratio,
                          out=np.zeros(np.broadcast(k, span).shape), where=self._log_ratio > 0)
            return self.p_min + (self.p_max - self.p_min) * np.clip(s, 0.0, 1.0)
        s = np.divide(k - self.k_min, span, out=np.zeros(np.broadcast(k, span).shape), where=span > 0)
        s = np.clip(s, 0.0, 1.0)
        if self.form == "tanh":
            s = 2.0 / self.tanh_b * np.arctanh(np.clip(s * math.tanh(0.5 * self.tanh_b), 0.0, 1.0 - 1e-16))
        return self.p_min + (self.p_max - self.p_min) * s

    def clamp(self, k: npt.ArrayLike) -> np.ndarray:
        """Clamp stiffness to ``[k_min, k_max]``; non-finite entries become ``k_safe``."""
        k = np.asarray(k, dtype=float)
        if not np.isfinite(k).all():
            k = np.where(np.isfinite(k), k, self.k_safe)
        return np.minimum(np.maximum(k, self.k_min), self.k_max)

    def skill_stiffness(self, k: npt.ArrayLike, *, indicator: bool) -> np.ndarray:
        """Per-joint stiffness from a skill's stiffness output ``k``: one step (n_stiffness,) ->
        (n_joints,), or a plan (N, n_stiffness) -> (N, n_joints).

        With ``indicator`` (a skill whose one stiffness dimension is the indicator p) through this
        mapping (one step by the fast path :meth:`stiffness_scalar`), else (a skill of per-joint
        stiffness) clamped by :meth:`clamp`. The one rule of dmp_planner and of the experiment's
        offline check.
        """
        if not indicator:
            return self.clamp(k)
        k = np.asarray(k, dtype=float)
        if k.ndim == 1:
            return self.stiffness_scalar(float(k[0]))
        return self.stiffness(k[:, 0])

    def rate_limit(self, k_prev: np.ndarray, k_target: np.ndarray, dt: float) -> np.ndarray:
        """One step of ``k_prev`` towards ``k_target`` with ``|dK| <= max_rate*dt``; clamped output."""
        k_prev = self.clamp(k_prev)
        dt = float(dt)
        step = self.max_rate * dt if (math.isfinite(dt) and dt > 0) else np.zeros(self.n_joints)
        k = k_prev + np.minimum(np.maximum(self.clamp(k_target) - k_prev, -step), step)
        return np.minimum(np.maximum(k, self.k_min), self.k_max)

    def toward_safe(self, k_prev: np.ndarray, dt: float) -> np.ndarray:
        """Ramp towards ``k_safe``: first order with ``safe_tau_s``, plus the rate limit."""
        k_prev = self.clamp(k_prev)
        dt = max(float(dt), 0.0) if math.isfinite(dt) else 0.0
        alpha = 1.0 - math.exp(-dt / self.safe_tau_s)
        return self.rate_limit(k_prev, k_prev + alpha * (self.k_safe - k_prev), dt)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        return {
            "version": MAPPING_VERSION,
            "units": self.units,
            "joint_names": list(self.joint_names),
            "form": self.form,
            "tanh_b": float(self.tanh_b),
            "p_min": float(self.p_min),
            "p_max": float(self.p_max),
            "k_min": self.k_min.tolist(),
            "k_max": self.k_max.tolist(),
            "k_safe": self.k_safe.tolist(),
            "max_rate": self.max_rate.tolist(),
            "safe_tau_s": float(self.safe_tau_s),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "") -> "StiffnessMapping":
        """Build from the YAML structure of ``config/stiffness_mapping.yaml`` (see that file)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"stiffness mapping {source}: expected a mapping at the top level")
        version = data.get("version", MAPPING_VERSION)
        if version != MAPPING_VERSION:
            raise ValueError(f"stiffness mapping {source}: version {version} not supported "
                             f"(this code reads version {MAPPING_VERSION})")
        known = {"version", "units", "joint_names", "form", "tanh_b", "p_min", "p_max", "k_min", "k_max",
                 "k_safe", "max_rate", "safe_tau_s", "description"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"stiffness mapping {source}: unknown key '{unknown[0]}'"
                             f"{closest_hint(unknown[0], known)}")
        try:
            names = tuple(str(n) for n in data["joint_names"])
            return cls(
                joint_names=names,
                k_min=data["k_min"], k_max=data["k_max"],
                form=str(data.get("form", "linear")),
                tanh_b=float(data.get("tanh_b", 3.0)),
                p_min=float(data.get("p_min", 0.0)), p_max=float(data.get("p_max", 1.0)),
                max_rate=data.get("max_rate", np.zeros(0)),
                k_safe=data.get("k_safe", np.zeros(0)),
                safe_tau_s=float(data.get("safe_tau_s", 0.5)),
                units=str(data.get("units", "N*m/rad")),
                source=source,
            )
        except KeyError as exc:
            raise ValueError(f"stiffness mapping {source}: missing key {exc}") from None
        except (TypeError, ValueError) as exc:
            msg = str(exc)
            if msg.startswith("stiffness mapping:") and source:
                msg = msg.replace("stiffness mapping:", f"stiffness mapping {source}:", 1)
            raise ValueError(msg) from None


def default_mapping_path() -> Path:
    """``config/stiffness_mapping.yaml`` of the installed package (or the source tree)."""
    from dmp_impedance.resources import config_path  # noqa: PLC0415 - keep import light

    return config_path(MAPPING_FILE)


def load_mapping(path: str | Path | None = None) -> StiffnessMapping:
    """Load and validate the indicator -> stiffness mapping (default: the package's config file).

    Raises ``ValueError`` (naming the file and the field) for invalid content and ``OSError``
    when the file cannot be read.
    """
    p = Path(path) if path else default_mapping_path()
    with open(p, encoding="utf-8") as fh:
        try:
            data = yaml.safe_load(fh)
        except yaml.YAMLError as exc:
            raise ValueError(f"stiffness mapping {p}: not valid YAML ({exc})") from None
    return StiffnessMapping.from_dict(data or {}, source=str(p))


def mapping_for_joints(mapping: StiffnessMapping, names: Sequence[str]) -> StiffnessMapping:
    """Sub-mapping restricted to (and ordered as) ``names``; unknown names raise ``ValueError``."""
    idx = []
    for n in names:
        if n not in mapping.joint_names:
            raise ValueError(f"stiffness mapping has no joint '{n}'")
        idx.append(mapping.joint_names.index(n))
    ix = np.asarray(idx, dtype=int)
    return StiffnessMapping(
        joint_names=tuple(names), k_min=mapping.k_min[ix], k_max=mapping.k_max[ix], form=mapping.form,
        tanh_b=mapping.tanh_b, p_min=mapping.p_min, p_max=mapping.p_max, max_rate=mapping.max_rate[ix],
        k_safe=mapping.k_safe[ix], safe_tau_s=mapping.safe_tau_s, units=mapping.units, source=mapping.source,
    )
