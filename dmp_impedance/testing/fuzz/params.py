"""Parameter cases: random, extreme and malformed values for one declared parameter."""
from __future__ import annotations

import math
from typing import Any


from dmp_impedance.testing.fuzz.values import Gen, INF, INT64_MAX, INT64_MIN, NAN

# =========================================================================== parameters
def param_cases(gen: Gen, name: str, descriptor: Any, n_random: int) -> list[tuple[str, Any]]:  # noqa: ARG001 - name: for callers' labels
    """(label, rcl_interfaces ParameterValue) cases for one declared parameter."""
    from rcl_interfaces.msg import ParameterType as T
    from rcl_interfaces.msg import ParameterValue
    r = gen.r
    t = descriptor.type

    def pv(kind: int, value: Any) -> ParameterValue:
        v = ParameterValue(type=kind)
        attr = {T.PARAMETER_BOOL: "bool_value", T.PARAMETER_INTEGER: "integer_value",
                T.PARAMETER_DOUBLE: "double_value", T.PARAMETER_STRING: "string_value",
                T.PARAMETER_BYTE_ARRAY: "byte_array_value", T.PARAMETER_BOOL_ARRAY: "bool_array_value",
                T.PARAMETER_INTEGER_ARRAY: "integer_array_value",
                T.PARAMETER_DOUBLE_ARRAY: "double_array_value",
                T.PARAMETER_STRING_ARRAY: "string_array_value"}.get(kind)
        if attr:
            setattr(v, attr, value)
        return v

    wrong = [(T.PARAMETER_BOOL, True), (T.PARAMETER_INTEGER, 7), (T.PARAMETER_DOUBLE, 0.5),
             (T.PARAMETER_STRING, "0.5"), (T.PARAMETER_BYTE_ARRAY, [b"\x01"]),
             (T.PARAMETER_BOOL_ARRAY, [True]), (T.PARAMETER_INTEGER_ARRAY, [1, 2]),
             (T.PARAMETER_DOUBLE_ARRAY, [0.5] * 7), (T.PARAMETER_STRING_ARRAY, ["a"]), (T.PARAMETER_NOT_SET, None)]
    cases: list[tuple[str, Any]] = [(f"type {k}", pv(k, v)) for k, v in wrong if k != t]
    fr = descriptor.floating_point_range[0] if descriptor.floating_point_range else None
    ir = descriptor.integer_range[0] if descriptor.integer_range else None
    if t == T.PARAMETER_DOUBLE:
        vals = [NAN, INF, -INF, 1e308, -1e308, -1.0, 0.0, 5e-324, 1e-9, 1e9]
        if fr is not None:
            vals += [fr.from_value, fr.to_value, math.nextafter(fr.from_value, -INF),
                     math.nextafter(fr.to_value, INF)]
            lo, hi = max(fr.from_value, -1e6), min(fr.to_value, 1e6)
        else:
            lo, hi = -1e3, 1e3
        vals += [r.uniform(lo, hi) for _ in range(n_random)]
        cases += [(f"{v!r}", pv(t, float(v))) for v in vals]
    elif t == T.PARAMETER_INTEGER:
        vals = [-1, 0, 1, INT64_MAX, INT64_MIN, 10 ** 9]
        if ir is not None:
            vals += [ir.from_value, ir.to_value, max(INT64_MIN, ir.from_value - 1), min(INT64_MAX, ir.to_value + 1)]
            lo, hi = max(ir.from_value, -10 ** 6), min(ir.to_value, 10 ** 6)
        else:
            lo, hi = -1000, 1000
        vals += [r.randint(lo, hi) for _ in range(n_random)]
        cases += [(f"{v}", pv(t, int(v))) for v in vals]
    elif t == T.PARAMETER_STRING:
        vals = ["", "x" * 10000, "\u00fcn\u00efc\u00f6de", "*", "[", "(", "../../../../etc/passwd",
                "/nonexistent/dir/file.yaml", "/", "/dev/null", "/proc/self/mem", "/proc/fuzz/out",
                gen.files["bad_yaml"], gen.files["evil_yaml"], gen.files["dir"], gen.files["binary"],
                gen.files["noperm"], "0-1,2-3", "0-99", "a-b", "a,,b", "1,2,nan", "-1,-2", "1e400"]
        vals += [gen.string() for _ in range(n_random)]
        cases += [(repr(v[:40]), pv(t, v)) for v in vals]
    elif t == T.PARAMETER_BOOL:
        cases += [("True", pv(t, True)), ("False", pv(t, False))]
    elif t == T.PARAMETER_DOUBLE_ARRAY:
        vals = [[], [NAN] * 7, [INF] * 7, [-INF], [1e308] * 7, [-1.0] * 7, [0.0] * 6, [0.0] * 8,
                [0.0] * 1000, [0.5], [0.5] * 7, [0.0] * 7, [1e-9] * 7, [5.0] * 7, [2.0] * 7]
        vals += [[r.uniform(-3.0, 3.0) for _ in range(r.choice([1, 6, 7, 8]))] for _ in range(n_random)]
        vals += [[r.uniform(0.0, 1.0)] for _ in range(n_random)]
        cases += [(f"{v[:3]}..len{len(v)}", pv(t, [float(x) for x in v])) for v in vals]
    elif t == T.PARAMETER_STRING_ARRAY:
        vals = [[], [""], ["*"], ["/robot/*"], ["["], ["x" * 1000] * 100, ["/a", "/a"], ["\u00fc"]]
        cases += [(f"{v[:2]}..len{len(v)}", pv(t, v)) for v in vals]
    elif t in (T.PARAMETER_INTEGER_ARRAY, T.PARAMETER_BOOL_ARRAY):
        cases += [("[]", pv(t, [])), ("big", pv(t, [INT64_MAX] * 3 if t == T.PARAMETER_INTEGER_ARRAY
                                              else [True] * 3))]
    r.shuffle(cases)
    return cases


def _empty_value(ptype: int) -> Any:
    """An empty array of an array type (the value of a parameter declared without one)."""
    from rcl_interfaces.msg import ParameterValue
    return ParameterValue(type=ptype)


