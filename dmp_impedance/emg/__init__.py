"""sEMG envelope, co-contraction stiffness indicator, health checks and calibration (no rclpy).

Pipeline per channel ``i`` (all causal, state carried between chunks, so processing a signal in
chunks gives exactly the same numbers as processing it at once):

1. sanitise: non-finite samples are replaced by the channel's last finite sample, values are
   clipped to ``+-input_limit`` (a NaN never reaches a filter state);
2. ``x_i = BP(u_i)``: Butterworth band-pass ``band`` (default 20-450 Hz, order 4); when
   ``fs < 1 kHz`` or the upper edge is too close to Nyquist, a high-pass at ``band[0]`` only;
   optional IIR notch(es) at ``notch_hz`` (and harmonics), quality ``notch_q``;
3. full-wave rectification ``|x_i|``;
4. optional causal moving average over ``W = ma_ms*fs/1000`` samples:
   ``A_i[n] = (1/W) sum_{k=0}^{W-1} |x_i[n-k]|``;
5. low-pass Butterworth ``lp_hz`` (default 2 Hz, order 2): envelope ``e_i`` (stream units);
6. normalisation ``a_i = clip((e_i - rest_i) / (mvc_i - rest_i), 0, 1)`` with the calibrated rest
   and maximal co-contraction levels;
7. co-contraction per channel group ``g`` (antagonistic pairs, e.g. ``0-1,2-3``):
   ``method="mean"``: ``c_g = mean_{i in g} a_i`` (Osu-Gomi sum index, scaled to [0,1]);
   ``method="min"``: ``c_g = min_{i in g} a_i`` (rises only with genuine co-contraction);
8. indicator ``p = sum_g w_g c_g / sum_g w_g`` over the valid groups, in [0, 1];
9. ``K = mapping(p)`` (see :mod:`dmp_impedance.robot.stiffness_map`), clamped and rate-limited.

The filters use ``scipy.signal`` second-order sections. For speed the hot path calls scipy's
compiled ``_sosfilt`` kernel directly (state layout ``(n_channels, n_sections, 2)``), which is what
:func:`scipy.signal.sosfilt` calls after its argument checks; the public function is the fallback
and the tests check both agree exactly.

Modules: :mod:`.filters` (steps 1-5, the envelope), :mod:`.cocontraction` (steps 6-8),
:mod:`.calibration` (rest and maximal levels from a recording), :mod:`.estimator` (the chunked
pipeline with health checks, step 9), :mod:`.sources` (synthetic and recorded signals, pacing).
"""
