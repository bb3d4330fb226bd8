"""Unit tests of the sEMG core (no ROS): envelope, co-contraction, mapping, health checks, sources."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sig
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dmp_impedance.emg.calibration import Calibration, calibrate_levels, detect_segments
from dmp_impedance.emg.cocontraction import CoContraction, normalize, parse_pairs
from dmp_impedance.emg.estimator import HealthConfig, StiffnessEstimator
from dmp_impedance.emg.filters import EnvelopeFilter, envelope
from dmp_impedance.emg.sources import (
    ActivationProfile,
    FileSource,
    Pacer,
    SyntheticConfig,
    SyntheticEmg,
    load_recording,
    save_recording,
    shwedyk_sos,
)
from dmp_impedance.robot.stiffness_map import StiffnessMapping, load_mapping, mapping_for_joints

FS = 2000.0
NAMES4 = ["biceps", "triceps", "flexor", "extensor"]
CHUNK_NS = int(20 * 1e9 / FS)


@pytest.fixture(scope="module")
def mapping() -> StiffnessMapping:
    return load_mapping()


def synth(seconds: float, profile: ActivationProfile, n_ch: int = 4, seed: int = 3, chunk: int = 20,
          **cfg) -> tuple[np.ndarray, np.ndarray]:
    g = SyntheticEmg(FS, n_ch, profile, SyntheticConfig(**cfg), seed=seed)
    xs, acts = [], []
    for _ in range(int(seconds * FS / chunk)):
        xs.append(g.generate(chunk))
        acts.append(g.last_activation)
    return np.vstack(xs), np.vstack(acts)


def feed(est: StiffnessEstimator, data: np.ndarray, t0_ns: int = 10**9, chunk: int = 20):
    outs = []
    for k in range(data.shape[0] // chunk):
        outs.append(est.process_chunk(t0_ns + k * int(chunk * 1e9 / FS), data[k * chunk:(k + 1) * chunk]))
    return outs


# =============================================================================== envelope filter
@pytest.mark.parametrize("kwargs", [{}, {"ma_ms": 0.0, "notch_hz": 0.0}, {"notch_hz": 60.0, "notch_harmonics": 3},
                                    {"ma_ms": 100.0, "lp_hz": 4.0, "lp_order": 4}])
def test_chunked_equals_whole_exactly(kwargs):
    rng = np.random.default_rng(0)
    x = rng.standard_normal((8000, 8)) * 0.3 + 0.05
    x[1234, 3] = np.nan
    x[4000:4010, 5] = np.inf
    whole = EnvelopeFilter(FS, 8, **kwargs).process(x)
    f = EnvelopeFilter(FS, 8, **kwargs)
    sizes = rng.integers(1, 97, size=400)
    parts, i = [], 0
    for n in sizes:
        parts.append(f.process(x[i:i + n]))
        i += n
        if i >= len(x):
            break
    parts.append(f.process(x[i:]))
    chunked = np.vstack(parts)
    assert chunked.shape == whole.shape
    assert np.array_equal(chunked, whole)  # bit-exact
    assert np.isfinite(whole).all()


def test_matches_public_scipy_reference():
    """The fast in-place kernel path equals a plain scipy.signal implementation of the same chain."""
    rng = np.random.default_rng(1)
    x = rng.standard_normal((6000, 3))
    f = EnvelopeFilter(FS, 3, ma_ms=50.0, notch_hz=50.0)
    ours = f.process(x)
    zi = sig.sosfilt_zi(f.sos_pre)[:, None, :] * x[0][None, :, None]  # (n_sec, n_ch, 2)
    y, _ = sig.sosfilt(f.sos_pre, x, axis=0, zi=np.moveaxis(zi, 2, 1))
    r = np.abs(y)
    w = f.ma_len
    r = sig.lfilter(np.full(w, 1.0 / w), [1.0], r, axis=0)
    ref = sig.sosfilt(f.sos_lp, r, axis=0)
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12)


def test_causal_nothing_before_step_onset():
    rng = np.random.default_rng(2)
    onset = 3000
    a = np.zeros((8000, 2))
    a[onset:] = rng.standard_normal((8000 - onset, 2))
    b = a.copy()
    b[onset:] *= 5.0  # same past, different future
    ea = EnvelopeFilter(FS, 2).process(a)
    eb = EnvelopeFilter(FS, 2).process(b)
    assert np.all(ea[:onset] == 0.0)
    assert np.array_equal(ea[:onset], eb[:onset])
    assert ea[onset + 1000:].min() > 0.1
    # and with a non-zero baseline: outputs before the onset do not depend on what follows
    base = rng.standard_normal((8000, 2)) * 0.01
    c, d = base.copy(), base.copy()
    d[onset:] += rng.standard_normal((8000 - onset, 2))
    assert np.array_equal(EnvelopeFilter(FS, 2).process(c)[:onset], EnvelopeFilter(FS, 2).process(d)[:onset])


def test_envelope_tracks_synthetic_activation():
    prof = ActivationProfile([0, 1, 2, 3.5, 4, 5.5, 6.5, 8], [0.0, 0.0, 0.9, 0.9, 0.3, 0.3, 0.7, 0.0])
    x, act = synth(16.0, prof)
    f = EnvelopeFilter(FS, 4)
    e = f.process(x)
    lag = int(round(f.delay_s * FS))
    for ch in range(4):
        r = np.corrcoef(e[lag:, ch], act[: len(act) - lag, ch])[0, 1]
        assert r >= 0.95, (ch, r)
    assert np.corrcoef(e[:, 0], act[:, 0])[0, 1] >= 0.95  # even without delay compensation


def test_smoothing_delay_matches_reference_table():
    # shared/reference/emg.md: 2nd-order Butterworth 2 Hz -> 114 ms, 4 Hz -> 56 ms (+-10 %)
    assert EnvelopeFilter(FS, 1, ma_ms=0, lp_hz=2.0).delay_s == pytest.approx(0.114, rel=0.1)
    assert EnvelopeFilter(200.0, 1, ma_ms=0, lp_hz=4.0).delay_s == pytest.approx(0.056, rel=0.1)
    assert EnvelopeFilter(FS, 1, ma_ms=50, lp_hz=2.0).delay_s == pytest.approx(0.114 + 0.025, rel=0.1)


def test_low_rate_uses_highpass_only():
    f = EnvelopeFilter(200.0, 8, notch_hz=50.0)
    assert f.highpass_only and f.band == (20.0, None) and f.notches == [50.0]
    out = f.process(np.random.default_rng(0).integers(-128, 128, size=(400, 8)).astype(float))
    assert out.shape == (400, 8) and np.isfinite(out).all()


def test_nan_never_poisons_state():
    rng = np.random.default_rng(4)
    x = rng.standard_normal((4000, 2))
    y = x.copy()
    y[1000, 0] = np.nan
    y[2000:2100, 1] = -np.inf
    y[3000, :] = np.nan
    f = EnvelopeFilter(FS, 2)
    out = f.process(y)
    assert np.isfinite(out).all() and f.state_finite()
    # sanitised = held last finite value
    z = x.copy()
    z[1000, 0] = z[999, 0]
    z[2000:2100, 1] = z[1999, 1]
    z[3000, :] = z[2999, :]
    assert np.array_equal(out, EnvelopeFilter(FS, 2).process(z))
    # a chunk that is entirely NaN at the very start
    g = EnvelopeFilter(FS, 2)
    assert np.isfinite(g.process(np.full((20, 2), np.nan))).all()
    assert np.isfinite(g.process(np.full((20, 2), 1e300))).all() and g.state_finite()


def test_line_noise_notch():
    prof = ActivationProfile([0.0], [0.0])
    clean, _ = synth(4.0, prof, n_ch=1, seed=5)
    noisy, _ = synth(4.0, prof, n_ch=1, seed=5, line_amp=0.2)
    sl = slice(int(1.0 * FS), None)
    e_clean = EnvelopeFilter(FS, 1, notch_hz=0.0).process(clean)[sl].mean()
    e_raw = EnvelopeFilter(FS, 1, notch_hz=0.0).process(noisy)[sl].mean()
    e_notch = EnvelopeFilter(FS, 1, notch_hz=50.0).process(noisy)[sl].mean()
    e_notch_clean = EnvelopeFilter(FS, 1, notch_hz=50.0).process(clean)[sl].mean()
    assert e_raw > 5 * e_clean
    assert e_notch < 1.2 * e_notch_clean


def test_filter_argument_validation():
    with pytest.raises(ValueError):
        EnvelopeFilter(0.0, 2)
    with pytest.raises(ValueError):
        EnvelopeFilter(FS, 0)
    with pytest.raises(ValueError):
        EnvelopeFilter(FS, 2, lp_hz=5000.0)
    with pytest.raises(ValueError):
        EnvelopeFilter(FS, 2).process(np.zeros((10, 3)))


# =============================================================================== normalisation, pairs
def test_normalize_and_cocontraction():
    rest, mvc = np.array([0.1, 0.2]), np.array([1.1, 0.7])
    a = normalize(np.array([[0.1, 0.2], [0.6, 0.45], [5.0, -1.0], [np.nan, 0.7]]), rest, mvc)
    np.testing.assert_allclose(a, [[0, 0], [0.5, 0.5], [1, 0], [0, 1]])
    cc = CoContraction(parse_pairs("0-1,2-3", 4), 4)
    act = np.array([[0.2, 0.6, 1.0, 1.0]])
    p, idx = cc.indicator(act)
    np.testing.assert_allclose(idx, [[0.4, 1.0]])
    assert p[0] == pytest.approx(0.7)
    p, _ = cc.indicator(act, np.array([True, False, True, True]))  # pair 0 unusable
    assert p[0] == pytest.approx(1.0)
    assert cc.indicator(act, np.array([False, True, True, False]))[0] is None
    mn = CoContraction(parse_pairs("0-1,2-3", 4), 4, weights=[3.0, 1.0], method="min")
    p, idx = mn.indicator(act)
    np.testing.assert_allclose(idx, [[0.2, 1.0]])
    assert p[0] == pytest.approx((3 * 0.2 + 1.0) / 4)
    allch = CoContraction(parse_pairs("", 3), 3)  # odd count -> one group of all channels
    assert allch.groups == [(0, 1, 2)]
    assert allch.indicator(np.array([[0.3, 0.6, 0.9]]), np.array([True, True, False]))[0][0] == pytest.approx(0.45)


def test_indicator_row_is_indicator_of_one_sample():
    """The estimator's one-sample path gives indicator()'s p and group indices, bit for bit,
    for every validity mask (mean and min, pairs and a larger group, weights, p clipped)."""
    rng = np.random.default_rng(11)
    for cc in (CoContraction(parse_pairs("0-1,2-3", 4), 4), CoContraction(parse_pairs("0-1,2-3", 4), 4, method="min"),
               CoContraction(parse_pairs("0-1-2,3", 4), 4, weights=[1.0, 3.0]),
               CoContraction(parse_pairs("", 4), 4)):
        for mask in range(16):
            valid = np.array([(mask >> i) & 1 == 1 for i in range(4)])
            for act in (rng.uniform(0, 1, (1, 4)), np.zeros((1, 4)), np.full((1, 4), -0.0), np.ones((1, 4))):
                p, idx = cc.indicator(act, valid)
                q, idx_row = cc.indicator_row(act, valid)
                assert np.array_equal(idx, idx_row)
                if p is None:
                    assert q is None
                else:
                    assert isinstance(q, float) and np.array_equal(np.array([q]), p)
                    assert math.copysign(1.0, q) == math.copysign(1.0, float(p[0]))


def test_sanitize_checked_matches_sanitize():
    """None for a clean chunk, else sanitize()'s counts; the same sanitised samples and carried state."""
    rng = np.random.default_rng(12)
    a, b = EnvelopeFilter(FS, 3), EnvelopeFilter(FS, 3)
    for k in range(40):
        x = rng.standard_normal((20, 3)) * 10.0 ** rng.integers(-3, 8)
        if k % 3 == 1:
            x[rng.integers(0, 20, 4), rng.integers(0, 3, 4)] = rng.choice([np.nan, np.inf, -np.inf], 4)
        if k == 7:
            x[:, 1] = np.nan
        if k == 9:
            x[:] = 1.7e308   # finite, but its sum overflows
        xa, ca = a.sanitize(x)
        xb, cb = b.sanitize_checked(x)
        assert np.array_equal(xa, xb) and np.array_equal(a._last_good, b._last_good)
        if np.isfinite(x).all():
            assert cb is None and not ca.any()
        else:
            assert cb is not None and np.array_equal(ca, cb)


@pytest.mark.parametrize("bad", ["0-1,1-2", "0-4", "a-b", "0-1,,x"])
def test_parse_pairs_rejects(bad):
    with pytest.raises(ValueError):
        parse_pairs(bad, 4)


# =============================================================================== stiffness mapping
def test_mapping_file_and_equations(mapping):
    assert mapping.joint_names == ("left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2")
    assert mapping.form == "exponential"
    np.testing.assert_array_equal(mapping.stiffness(mapping.p_min), mapping.k_min)
    np.testing.assert_array_equal(mapping.stiffness(0.0), mapping.k_min)      # below the relaxed level
    np.testing.assert_allclose(mapping.stiffness(1.0), mapping.k_max)
    np.testing.assert_allclose(mapping.stiffness(7.0), mapping.k_max)
    np.testing.assert_array_equal(mapping.stiffness(np.nan), mapping.k_min)
    # exponential: the geometric mean of the bounds half way, equal factors for equal steps
    mid = 0.5 * (mapping.p_min + mapping.p_max)
    np.testing.assert_allclose(mapping.stiffness(mid), np.sqrt(mapping.k_min * mapping.k_max))
    np.testing.assert_allclose(mapping.stiffness(0.9) / mapping.stiffness(0.8),
                               mapping.stiffness(0.7) / mapping.stiffness(0.6))
    ps = np.linspace(mapping.p_min, 1, 11)
    ks = mapping.stiffness(ps)
    assert ks.shape == (11, 7) and np.all(np.diff(ks, axis=0) > 0)
    np.testing.assert_allclose(mapping.indicator(ks)[:, 0], ps, atol=1e-12)
    for p in ps:
        np.testing.assert_allclose(mapping.stiffness_scalar(p), mapping.stiffness(p))
    np.testing.assert_allclose(mapping.shape(ps)[:, 0],
                               (ks[:, 0] - mapping.k_min[0]) / (mapping.k_max[0] - mapping.k_min[0]), atol=1e-12)
    lin = StiffnessMapping.from_dict({**mapping.to_dict(), "form": "linear", "p_min": 0.0})
    np.testing.assert_array_equal(lin.stiffness(0.0), lin.k_min)
    np.testing.assert_allclose(lin.stiffness(0.5), (lin.k_min + lin.k_max) / 2)
    th = StiffnessMapping.from_dict({**lin.to_dict(), "form": "tanh", "tanh_b": 4.0})
    np.testing.assert_allclose(th.stiffness(0.0), th.k_min)
    np.testing.assert_allclose(th.stiffness(1.0), th.k_max)
    s = th.shape(0.3)
    assert s == pytest.approx(math.tanh(0.6) / math.tanh(2.0))
    assert th.stiffness(0.3)[0] > lin.stiffness(0.3)[0]  # saturating form is above linear
    np.testing.assert_allclose(th.indicator(th.stiffness(ps))[:, 2], ps, atol=1e-9)
    np.testing.assert_allclose(th.stiffness_scalar(0.3), th.stiffness(0.3))
    with pytest.raises(ValueError, match="k_min' > 0"):
        StiffnessMapping.from_dict({**mapping.to_dict(), "k_min": [0.0] * 7, "k_safe": [0.0] * 7})
    with pytest.raises(ValueError, match="did you mean k_max"):
        StiffnessMapping.from_dict({**mapping.to_dict(), "k_maxx": [1.0] * 7})
    sub = mapping_for_joints(mapping, ["left_e1", "left_s0"])
    np.testing.assert_array_equal(sub.k_max, [mapping.k_max[3], mapping.k_max[0]])
    np.testing.assert_allclose(sub.stiffness(0.9), mapping.stiffness(0.9)[[3, 0]])


def test_mapping_rate_limit_and_safe_ramp(mapping):
    k = mapping.k_min.copy()
    k1 = mapping.rate_limit(k, mapping.k_max, 0.01)
    np.testing.assert_allclose(k1 - k, mapping.max_rate * 0.01)
    k = mapping.k_max.copy()
    prev = k
    for _ in range(300):
        k = mapping.toward_safe(k, 0.01)
        assert np.all(k <= prev + 1e-12) and np.all(k >= mapping.k_safe - 1e-12)
        assert np.all(prev - k <= mapping.max_rate * 0.01 + 1e-9)
        prev = k
    np.testing.assert_allclose(k, mapping.k_safe, atol=0.05 * (mapping.k_max - mapping.k_min).max())
    np.testing.assert_array_equal(mapping.clamp([np.nan] * 7), mapping.k_safe)


@pytest.mark.parametrize("change, field", [({"k_max": [1.0] * 7}, "k_max"), ({"form": "cubic"}, "form"),
                                           ({"k_safe": [100.0] * 7}, "k_safe"), ({"k_min": [1.0] * 3}, "k_min"),
                                           ({"p_max": -1.0}, "p_min"), ({"version": 2}, "version"),
                                           ({"bogus": 1}, "unknown")])
def test_mapping_validation(mapping, change, field, tmp_path):
    d = {**mapping.to_dict(), **change}
    with pytest.raises(ValueError, match=field):
        StiffnessMapping.from_dict(d, source="x.yaml")
    import yaml

    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(d))
    with pytest.raises(ValueError, match="m.yaml"):
        load_mapping(path)


# =============================================================================== estimator health
def make_est(mapping, **health) -> StiffnessEstimator:
    return StiffnessEstimator(FS, NAMES4, mapping, groups="0-1,2-3", default_rest=0.0075, default_mvc=0.78,
                              health=HealthConfig(**health))


def steady(level: float, seconds: float = 2.0, seed: int = 7, **cfg) -> np.ndarray:
    return synth(seconds, ActivationProfile([0.0], [level]), seed=seed, **cfg)[0]


def test_estimator_levels_and_bounds(mapping):
    est = make_est(mapping)
    outs = feed(est, np.vstack([steady(0.0, 2.0), steady(1.0, 2.0, seed=8)]))
    assert outs[0].level == "WARMUP"
    assert outs[99].level == "OK"
    assert outs[199].p < 0.05
    assert outs[-1].p > 0.9
    assert np.allclose(outs[-1].k, mapping.stiffness(outs[-1].p), rtol=0.05)
    for a, b in zip(outs, outs[1:]):
        assert np.all(np.abs(b.k - a.k) <= mapping.max_rate * 0.01 + 1e-9)
        assert np.all(b.k >= mapping.k_min) and np.all(b.k <= mapping.k_max) and 0 <= b.p <= 1


def test_duplicates_and_out_of_order_dropped(mapping):
    est = make_est(mapping)
    x = steady(0.5, 1.5)
    feed(est, x[:1200])  # chunks 0..59
    t_last = 10**9 + 59 * CHUNK_NS
    assert est.process_chunk(t_last, x[1180:1200]) is None
    assert est.process_chunk(t_last - 5 * CHUNK_NS, x[1080:1100]) is None
    assert est.counts["duplicates"] == 1 and est.counts["out_of_order"] == 1
    out = est.process_chunk(t_last + CHUNK_NS, x[1200:1220])
    assert out is not None and any("dropped" in r for r in out.reasons) and out.level == "DEGRADED"


def test_short_gap_bridged_long_gap_resets(mapping):
    est = make_est(mapping)
    x = steady(0.6, 6.0)
    chunks = [x[i:i + 20] for i in range(0, len(x), 20)]
    t = lambda k: 10**9 + k * CHUNK_NS  # noqa: E731
    for k in range(150):
        est.process_chunk(t(k), chunks[k])
    p_before = est.p
    # 50 ms gap: bridged, no reset, no zero fill (the envelope stays near its level)
    out = est.process_chunk(t(155), chunks[155])
    assert est.counts["gaps_bridged"] == 1 and est.counts["gap_resets"] == 0
    assert out.p > 0.8 * p_before and out.level == "DEGRADED"
    for k in range(156, 200):
        est.process_chunk(t(k), chunks[k])
    k_before = est.k.copy()
    # 300 ms gap: reset + warm-up, K held during warm-up, never zero-filled
    outs = [est.process_chunk(t(k), chunks[k]) for k in range(230, 300)]
    assert est.counts["gap_resets"] == 1
    assert outs[0].level == "WARMUP" and any("reset" in r for r in outs[0].reasons)
    warm = [o for o in outs if o.level == "WARMUP"]
    assert 40 <= len(warm) <= 52
    for o in warm:
        np.testing.assert_array_equal(o.k, k_before)
    assert outs[-1].level in ("OK", "DEGRADED") and outs[-1].p > 0.8 * p_before


def test_nonfinite_channel_excluded(mapping):
    est = make_est(mapping)
    x = steady(0.5, 3.0)
    x[2000:2400, 1] = np.nan  # 200 ms of NaN on triceps
    x[2500, 3] = np.inf       # one sample: sanitised, channel kept
    outs = feed(est, x)
    o = outs[2100 // 20]
    assert not o.channel_valid[1] and o.channel_valid[3]
    assert any("triceps" in r and "non-finite" in r for r in o.reasons)
    assert o.level == "DEGRADED" and np.isfinite(o.p) and est.filter.state_finite()
    assert outs[-1].channel_valid.all()
    assert est.counts["nonfinite_samples"] == 401


def test_clipping_flagged(mapping):
    est = make_est(mapping, full_scale=0.5)
    x = np.clip(steady(1.0, 2.0), -0.5, 0.5)
    outs = feed(est, x)
    assert est.counts["saturated_chunks"] > 10
    assert any("saturated" in r for r in outs[-1].reasons) and outs[-1].level == "DEGRADED"
    assert make_est(mapping).process_chunk(0, x[:20]).reasons == ["filters settling after (re)start; K held"]


def test_flat_line_excludes_pair_and_all_flat_faults(mapping):
    est = make_est(mapping)
    x = steady(0.5, 4.0)
    x[4000:, 2] = 0.0  # forearm flexor electrode off (Trigno sends zeros)
    outs = feed(est, x[:6000])
    o = outs[-1]
    assert not o.channel_valid[2] and o.channel_valid[[0, 1, 3]].all()
    assert any("flat line" in r for r in o.reasons)
    assert o.group_indices.shape == (2,)
    # p now comes from the biceps/triceps pair alone
    act = normalize(o.envelope[-1], est.rest, est.mvc)
    assert o.p == pytest.approx(act[:2].mean())
    # everything off -> FAULT, K ramps to the safe stiffness, stays in bounds
    est2 = make_est(mapping)
    y = steady(1.0, 3.0)
    y[3000:] = 0.0
    outs = feed(est2, y)
    assert outs[-1].level == "FAULT" and "no usable channel group" in outs[-1].reasons
    assert np.all(outs[-1].k < outs[3000 // 20].k)
    assert np.all(outs[-1].k >= mapping.k_safe)


def test_flat_line_with_calibrated_noise_floor(mapping):
    rest = np.full(4, 0.0075)
    calib = Calibration(NAMES4, rest=rest, mvc=np.full(4, 0.78), rest_std=np.full(4, 0.01), sample_rate_hz=FS)
    est = StiffnessEstimator(FS, NAMES4, mapping, calibration=calib)
    x = steady(0.3, 2.0)
    x[2000:, 0] = 1e-4 * np.random.default_rng(0).standard_normal(2000)  # amplifier noise only
    outs = feed(est, x)
    assert not outs[-1].channel_valid[0] and outs[-1].channel_valid[1:].all()


def test_stale_ramps_to_safe(mapping):
    est = make_est(mapping)
    feed(est, steady(1.0, 2.0))
    k0 = est.k.copy()
    assert np.all(k0 > mapping.k_safe)
    prev = k0
    for i in range(200):
        o = est.stale(0.01, 0.1 + 0.01 * i)
        assert o.level == "STALE" and np.all(o.k <= prev + 1e-12)
        prev = o.k
    # 2 s = 4 time constants: within e^-4 (< 2 %) of the range from k_safe
    assert np.all(prev - mapping.k_safe <= 0.02 * (mapping.k_max - mapping.k_min))


def test_rate_mismatch_flagged(mapping):
    est = make_est(mapping)
    x = steady(0.5, 5.0)
    # the stream really runs at 1800 Hz: stamps advance 11.1 ms per 20-sample chunk
    for k in range(len(x) // 20):
        est.process_chunk(10**9 + int(k * 20 * 1e9 / 1800.0), x[k * 20:(k + 1) * 20])
    assert est.counts["rate_mismatch"] >= 1
    assert any("configured 2000 Hz" in r for r in est.reasons)


def test_wrong_layout_raises_and_counts(mapping):
    est = make_est(mapping)
    with pytest.raises(ValueError):
        est.process_chunk(0, np.zeros((20, 3)))
    with pytest.raises(ValueError):
        est.process_chunk(0, np.zeros((0, 4)))
    assert est.counts["bad_layout"] == 2


BOUNDED = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=60, deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(1, 40), st.integers(-3, 3), st.sampled_from(["noise", "const", "wild"]),
                          BOUNDED), min_size=1, max_size=25),
       st.integers(0, 2**31 - 1))
def test_property_any_input_keeps_p_and_k_bounded(seq, seed):
    mapping = load_mapping()
    est = StiffnessEstimator(FS, NAMES4, mapping, groups="0-1,2-3", health=HealthConfig(full_scale=5.0, warmup_s=0.01))
    rng = np.random.default_rng(seed)
    stamp = 10**9
    k_prev = est.k.copy()
    for n, jump, kind, value in seq:
        if kind == "noise":
            x = rng.standard_normal((n, 4)) * (min(abs(value), 1e6) if math.isfinite(value) else 1.0)
        elif kind == "const":
            x = np.full((n, 4), value)
        else:
            x = rng.choice(np.array([np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0, 5.0, value]), size=(n, 4))
        stamp += jump * CHUNK_NS
        out = est.process_chunk(stamp, x)
        if out is None:
            continue
        assert 0.0 <= out.p <= 1.0 and math.isfinite(out.p)
        assert np.all(np.isfinite(out.k)) and np.all(out.k >= mapping.k_min) and np.all(out.k <= mapping.k_max)
        assert np.all(np.abs(out.k - k_prev) <= mapping.max_rate * n / FS + 1e-9)
        assert np.isfinite(out.envelope).all()
        assert out.level in ("OK", "WARMUP", "DEGRADED", "FAULT")
        k_prev = out.k
        stamp += n * int(1e9 / FS)
    assert est.filter.state_finite()


@settings(max_examples=40, deadline=None, database=None, derandomize=True)
@given(st.lists(st.lists(BOUNDED, min_size=3, max_size=3), min_size=1, max_size=60), st.integers(1, 7))
def test_property_filter_output_finite(rows, split):
    x = np.array(rows, dtype=float)
    f = EnvelopeFilter(FS, 3)
    outs = [f.process(x[:split]), f.process(x[split:])]
    assert all(np.isfinite(o).all() for o in outs) and f.state_finite()


# =============================================================================== calibration (pure)
def calib_recording() -> tuple[np.ndarray, ActivationProfile]:
    prof = ActivationProfile([0, 4, 4.5, 8, 8.5, 11, 11.5, 15, 15.5, 18],
                             [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0], loop=False)
    return synth(18.0, prof, seed=11)[0], prof


def test_calibrate_levels_given_and_detected(mapping):
    x, _ = calib_recording()
    given_ = calibrate_levels(x, FS, NAMES4, rest=(0.0, 4.0), mvc=[(4.5, 8.0), (11.5, 15.0)])
    det = calibrate_levels(x, FS, NAMES4)
    assert det.segments["detected"] and not given_.segments["detected"]
    (r0, r1), highs = detect_segments(envelope(x, FS), FS)
    assert len(highs) == 2 and r1 - r0 >= 2.0
    for c in (given_, det):
        assert np.all(c.rest < 0.02) and np.all(c.mvc > 0.6) and np.all(c.mvc < 1.0)
        assert np.all(c.rest_std > 0.005) and np.all(c.rest_std < 0.02)
    np.testing.assert_allclose(det.mvc, given_.mvc, rtol=0.05)
    # the estimator using it reads ~0 at rest and ~1 at maximal co-contraction
    est = StiffnessEstimator(FS, NAMES4, mapping, calibration=given_)
    outs = feed(est, x)
    assert outs[int(3.5 * FS) // 20].p < 0.05
    assert outs[int(7.5 * FS) // 20].p > 0.85


def test_calibration_roundtrip_and_errors(tmp_path):
    x, _ = calib_recording()
    c = calibrate_levels(x, FS, NAMES4, rest=(0.0, 4.0), mvc=[(4.5, 8.0)])
    c.save(tmp_path / "c.yaml")
    d = Calibration.load(tmp_path / "c.yaml")
    np.testing.assert_allclose(d.mvc, c.mvc)
    assert d.channel_names == NAMES4 and d.filter["lp_hz"] == 2.0
    with pytest.raises(ValueError, match="outside"):
        calibrate_levels(x, FS, NAMES4, rest=(0.0, 4.0), mvc=[(17.0, 30.0)])
    with pytest.raises(ValueError, match="maximal level not above rest"):
        calibrate_levels(x, FS, NAMES4, rest=(4.5, 8.0), mvc=[(0.5, 4.0)])
    with pytest.raises(ValueError, match="constant"):
        calibrate_levels(np.zeros((4000, 2)), FS)
    (tmp_path / "bad.yaml").write_text("version: 7\n")
    with pytest.raises(ValueError, match="bad.yaml"):
        Calibration.load(tmp_path / "bad.yaml")


# =============================================================================== sources
def test_synthetic_source_spectrum_and_determinism():
    prof = ActivationProfile([0.0], [1.0])
    a, _ = synth(4.0, prof, n_ch=2, seed=21)
    b, _ = synth(4.0, prof, n_ch=2, seed=21)
    c, _ = synth(4.0, prof, n_ch=2, seed=22)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    f, pxx = sig.welch(a[:, 0], FS, nperseg=2048)
    cum = np.cumsum(pxx)
    median = f[np.searchsorted(cum, cum[-1] / 2)]
    assert 60.0 <= median <= 90.0
    assert a.std() == pytest.approx(1.0, rel=0.1)
    imp = np.zeros(4000)
    imp[0] = 1
    assert np.sum(sig.sosfilt(shwedyk_sos(FS), imp) ** 2) == pytest.approx(1.0, rel=1e-6)
    x, _ = synth(1.0, prof, n_ch=2, clip_level=0.5, line_amp=0.1, baseline_amp=0.2, artefact_rate_hz=5.0, offset=0.1)
    assert np.abs(x).max() <= 0.5 and np.isfinite(x).all()


def test_activation_profile_loop_and_csv(tmp_path):
    p = ActivationProfile([0, 1, 2], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(p(np.array([0.5, 2.5, 3.0]), 2), [[0.5, 0.5], [0.5, 0.5], [1.0, 1.0]])
    (tmp_path / "p.csv").write_text("t,a,b\n0,0,1\n1,1,0\n")
    q = ActivationProfile.from_csv(tmp_path / "p.csv", loop=False)
    np.testing.assert_allclose(q(np.array([0.25, 5.0]), 2), [[0.25, 0.75], [1.0, 0.0]])
    with pytest.raises(ValueError):
        ActivationProfile([0, 0], [0, 1])
    with pytest.raises(ValueError):
        q(np.array([0.0]), 3)


@pytest.mark.parametrize("ext", [".npz", ".csv", ".npy"])
def test_recording_roundtrip(tmp_path, ext):
    x = np.random.default_rng(0).standard_normal((500, 3))
    path = tmp_path / f"r{ext}"
    save_recording(path, x, FS, ["a", "b", "c"])
    npy = ext == ".npy"
    rec = load_recording(path, fs=FS if npy else None, channel_names=["a", "b", "c"] if npy else None)
    assert rec.fs == pytest.approx(FS) and rec.channel_names == ["a", "b", "c"]
    np.testing.assert_allclose(rec.data, x, rtol=1e-8)
    src = FileSource(rec, loop=True)
    y = np.vstack([src.generate(70) for _ in range(10)])
    np.testing.assert_array_equal(y, x[np.arange(700) % 500])
    once = FileSource(rec, loop=False)
    assert sum(once.generate(200).shape[0] for _ in range(4)) == 500 and once.exhausted
    if ext == ".npy":
        with pytest.raises(ValueError, match="sample rate"):
            load_recording(path)


def test_pacer_no_drift_over_ten_minutes():
    fs, chunk, t0 = 2000.0, 20, 1_700_000_000 * 10**9
    pacer = Pacer(fs, chunk, t0)
    rng = np.random.default_rng(0)
    now = t0
    sent = 0
    worst = 0.0
    while now - t0 < 600 * 10**9:
        now += int(rng.uniform(2e6, 18e6))  # jittery timer: 2..18 ms
        for k in pacer.due(now):
            assert k == sent and pacer.stamp_ns(k) == t0 + round(k * chunk * 1e9 / fs)
            sent += 1
        lag = (now - t0) / 1e9 - sent * chunk / fs  # wall-clock time minus streamed time
        assert 0.0 <= lag < chunk / fs
        worst = max(worst, lag)
    assert sent == int((now - t0) * fs / (chunk * 1e9))
    # a 2 s stall: at most max_burst chunks are sent late, the rest is skipped (stamp gap)
    before = pacer.next_index
    burst = list(pacer.due(now + 2 * 10**9))
    assert len(burst) == pacer.max_burst and pacer.skipped == 200 - pacer.max_burst
    assert burst[0] == before + pacer.skipped
