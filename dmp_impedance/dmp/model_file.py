"""The model file: one versioned, human-readable YAML document per learned model.

Layout: ``format`` (which class wrote it), ``version`` (:data:`MODEL_VERSION`), ``equations``
(:data:`EQUATIONS_TEXT`, what the numbers mean), then the class's own fields
(:meth:`dmp_impedance.dmp.dmp.DMP.to_dict`, :meth:`dmp_impedance.dmp.impedance_dmp.ImpedanceDMP.save`).
Reading checks format and version and raises ValueError naming the file.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from dmp_impedance.yaml_files import read_yaml_mapping

MODEL_FORMAT = "dmp_impedance.ImpedanceDMP"
MODEL_FORMAT_DMP = "dmp_impedance.DMP"
MODEL_VERSION = 1

EQUATIONS_TEXT = {
    "canonical": "tau*ds/dt = -alpha_s*s ; s(t) = exp(-alpha_s*t/tau)",
    "transformation": "tau*dy/dt = v ; tau*dv/dt = K*(g-y) - D*v + F(s) ; K = alpha_z*beta_z, D = alpha_z",
    "forcing": "f(s) = s*sum(w_i*psi_i(s))/sum(psi_i(s)) ; psi_i(s) = exp(-h_i*(s-c_i)^2)",
    "pastor": "F(s) = K*f(s) - K*(g-y0)*s^goal_gate_power  (Hoffmann/Pastor 2009 with goal_gate_power=1)",
    "ijspeert": "F(s) = (g-y0)*f(s)  (guarded dims: F(s) = range*f(s))",
    "discretisation": "exact solution of the linear system per step with first-order hold of F",
    "phase_stopping": "tau_eff = tau*(1 + phase_stop_gain*e), e = tracking error",
    "stiffness_encoding": "log: y = ln(k), k = clip(exp(y), k_min, k_max) ; linear: y = k, k = clip(y, k_min, k_max)",
}



def write_model(path: str | Path, fmt: str, body: dict[str, Any], equations: dict[str, str]) -> None:
    doc = {"format": fmt, "version": MODEL_VERSION, "equations": dict(equations)}
    doc.update(body)
    Path(path).write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100))


def read_model(path: str | Path, fmt: str) -> dict[str, Any]:
    p = Path(path)
    doc = read_yaml_mapping(p, "model file")
    if doc.get("format") != fmt:
        raise ValueError(f"{p}: format is {doc.get('format')!r}, expected {fmt!r}")
    if doc.get("version") != MODEL_VERSION:
        raise ValueError(f"{p}: model format version {doc.get('version')!r} is not supported "
                         f"(this dmp_impedance reads version {MODEL_VERSION})")
    return doc
