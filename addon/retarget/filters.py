"""Temporal filtering of per-frame channels before baking: One Euro, Kalman (RTS) or none.

``smooth(values, times, names, method, **params)`` filters ``(N, C)`` channels sampled at
``times`` (seconds). Channels are treated by class, from their names:

- blink channels (name contains "blink", any case) get much lighter filtering so a 2–3-frame
  blink keeps its depth;
- pose channels (name ends in yaw / pitch / roll, radians) get their own parameters;
- everything else (ARKit coefficients in [0, 1]) uses the main parameters.

NaN (face absent) stays NaN and the filter restarts on the first finite sample after a gap:
nothing is smeared across gaps.

``oneeuro``: the One Euro filter (Casiez, Roussel & Vogel, CHI 2012), an adaptive low-pass whose
cutoff rises with speed (``cutoff = min_cutoff + beta * |dx/dt|``), vectorised over channels.
``kalman``: a constant-velocity Kalman filter (white-acceleration process noise of spectral
density ``process_noise``, measurement standard deviation ``measurement_noise``) followed by a
Rauch–Tung–Striebel backward pass: an offline smoother with no lag.

Defaults (issue 12): both passes of the One Euro filter run forward then backward over the whole clip
(``zero_lag``; offline bakes need no causal filter), per region (``channel_class``: mouth fast, brows
and head steadier, blinks light), and prominent extrema (``peak_prominence``: a sample that is the
max / min of 3 frames each side and stands that far above / below both sides, e.g. a sung syllable's
jaw peak) keep their tracked value, the frames beside them half way. ``strength`` (and
``mouth_strength``, ``brow_strength``, ``eye_strength``, ``blink_strength``, ``pose_strength``;
``parse_strength`` reads "1.5" or "mouth=0.5,brows=2") divides the cutoffs (Kalman: multiplies the
measurement noise) and multiplies the prominence; 0 leaves those channels unfiltered.

Measured with ``benchmark`` (jitter = mean |second difference|; lag = cross-correlation peak; jaw
peaks = min over ``peaks(jawOpen)`` of the filtered max within a frame / the raw peak), main tracks of
../shared/data/media, tracked with ``track_video``:

    clip (coefficients)         filter                    jitter reduction  lag (frames)  jaw peaks kept
    short_hamilton_clip, 91 f   one-pass One Euro (old)   58 %              0.43          71 %
                                default (zero-lag)        57 %              0.01          100 %
                                kalman (RTS, default)     49 %              0.01          100 %
    obama, 55 f                 one-pass One Euro (old)   51 %              0.39          91 %
                                default (zero-lag)        61 %              0.04          100 %
    head rotation: hamilton 84 % (old 57 %), obama 71 % (old 47 %) jitter reduction, lag 0.02 frame.

``tests/retarget/test_filters.py::test_hamilton_jaw_peaks_kept_and_jitter_removed`` checks it.
"""
from __future__ import annotations

import re

import numpy as np

from ..errors import InputError

FILTERS = ("oneeuro", "kalman", "none")

# Regions (``channel_class``) the strength can be set for, and the CLI / sidebar names of them.
REGIONS = {"mouth": "mouth", "brows": "brow", "eyes": "eye", "blink": "blink", "head": "pose"}

ONEEURO_DEFAULTS = {
    "min_cutoff": 2.0,        # Hz at rest (each of the two passes)
    "beta": 1.0,              # Hz of extra cutoff per unit/s of speed
    "d_cutoff": 1.0,          # Hz: cutoff of the speed estimate (the paper's value)
    "zero_lag": 1.0,          # 1: forward-backward (offline bakes, no lag); 0: one causal pass
    "peak_prominence": 0.10,  # extrema standing this far above / below both sides are kept (0: off)
    "strength": 1.0,          # > 1 smooths more (cutoffs / strength, prominence * strength); 0: no filter
    "blink_min_cutoff": 12.0,
    "blink_beta": 10.0,
    "brow_min_cutoff": 1.5,   # brows steadier than the mouth
    "brow_peak_prominence": 0.15,
    "pose_min_cutoff": 2.0,   # radians
    "pose_beta": 1.0,
    "pose_peak_prominence": 0.10,
}
KALMAN_DEFAULTS = {
    "process_noise": 40.0,           # acceleration spectral density, units^2 / s^3
    "measurement_noise": 0.02,       # measurement std, units
    "peak_prominence": 0.10,
    "strength": 1.0,                 # measurement_noise * strength
    "blink_process_noise": 200.0,
    "blink_measurement_noise": 0.005,
    "brow_peak_prominence": 0.15,
    "pose_process_noise": 4.0,       # rad^2 / s^3
    "pose_measurement_noise": 0.01,  # rad
    "pose_peak_prominence": 0.10,
}
for _defaults in (ONEEURO_DEFAULTS, KALMAN_DEFAULTS):      # per-region strength: mouth_strength, ...
    _defaults.update({f"{c}_strength": 1.0 for c in REGIONS.values()})

_POSE = re.compile(r"(yaw|pitch|roll)$", re.I)
_MOUTH = re.compile(r"^(mouth|jaw|cheek|tongue|nose|lip)", re.I)


def channel_class(name: str) -> str:
    """``"blink"``, ``"pose"``, ``"mouth"``, ``"brow"``, ``"eye"`` or ``""`` (anything else) for a name."""
    if "blink" in name.lower():
        return "blink"
    if _POSE.search(name):
        return "pose"
    if _MOUTH.match(name):
        return "mouth"
    if name.lower().startswith("brow"):
        return "brow"
    if name.lower().startswith("eye"):
        return "eye"
    return ""


def _per_channel(names, params: dict, key: str) -> np.ndarray:
    out = np.empty(len(names))
    for i, n in enumerate(names):
        cls = channel_class(n)
        out[i] = params.get(f"{cls}_{key}", params[key]) if cls else params[key]
    return out


def _params(method: str, given: dict) -> dict:
    defaults = ONEEURO_DEFAULTS if method == "oneeuro" else KALMAN_DEFAULTS if method == "kalman" else {}
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise InputError(f"unknown {method} filter parameter(s) {unknown}; known: {sorted(defaults)}")
    out = dict(defaults, **given)
    for k, v in out.items():
        strict = "cutoff" in k or "measurement" in k
        if not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0 or (strict and v == 0):
            raise InputError(f"{method} filter parameter {k} must be a {'positive' if strict else 'non-negative'}"
                             f" number, got {v!r}")
    return out


def parse_strength(text) -> dict:
    """Filter parameters from a strength setting: a number (every region) or ``REGION=FACTOR`` pairs
    (regions: mouth, brows, eyes, blink, head), e.g. ``1.5`` or ``mouth=0.5,brows=2``."""
    if isinstance(text, (int, float)):
        pairs = [("", float(text))]
    else:
        pairs = []
        for part in filter(None, (p.strip() for p in str(text).split(","))):
            name, sep, value = part.rpartition("=")
            try:
                factor = float(value)
            except ValueError:
                raise InputError(f"filter strength expects a number or REGION=FACTOR pairs, got '{part}'") from None
            name = name.strip()
            if sep and name not in REGIONS:
                raise InputError(f"unknown filter region '{name}' (regions: {', '.join(REGIONS)})")
            pairs.append((name if sep else "", factor))
    out = {}
    for name, factor in pairs:
        if not np.isfinite(factor) or factor < 0:
            raise InputError(f"filter strength must be a non-negative number, got {factor}")
        out[f"{REGIONS[name]}_strength" if name else "strength"] = factor
    return out


def _keep_extrema(raw: np.ndarray, smoothed: np.ndarray, prominence: np.ndarray, reach: int = 3) -> np.ndarray:
    """``smoothed`` with the raw value put back at prominent extrema (a jaw peak, a lip closure):
    a sample that is the max (min) of the ``reach`` frames on each side and stands ``prominence`` above
    (below) the lowest (highest) sample on *each* side keeps its raw value; the samples beside it blend
    half way. Jitter is far smaller than a syllable's peak, so it is still smoothed away."""
    n = len(raw)
    if n < 3:
        return smoothed
    pad = np.pad(raw, ((reach, reach), (0, 0)), mode="edge")
    left = np.stack([pad[reach - k:reach - k + n] for k in range(1, reach + 1)])
    right = np.stack([pad[reach + k:reach + k + n] for k in range(1, reach + 1)])
    with np.errstate(invalid="ignore"):
        up = (raw >= left.max(0)) & (raw >= right.max(0)) & (raw - left.min(0) >= prominence) \
            & (raw - right.min(0) >= prominence)
        down = (raw <= left.min(0)) & (raw <= right.min(0)) & (left.max(0) - raw >= prominence) \
            & (right.max(0) - raw >= prominence)
    hit = (up | down) & (prominence > 0) & np.isfinite(raw)
    w = hit.astype(np.float64)
    w[1:] = np.maximum(w[1:], 0.5 * hit[:-1])
    w[:-1] = np.maximum(w[:-1], 0.5 * hit[1:])
    out = smoothed + w * (raw - smoothed)
    return np.where(np.isfinite(out), out, smoothed)


def _alpha(cutoff, dt):
    tau = 1.0 / (2 * np.pi * cutoff)
    return 1.0 / (1.0 + tau / dt)


def _one_euro(v: np.ndarray, t: np.ndarray, min_cutoff, beta, d_cutoff) -> np.ndarray:
    n, c = v.shape
    out = np.full((n, c), np.nan)
    x_hat = np.zeros(c)
    dx_hat = np.zeros(c)
    live = np.zeros(c, bool)
    for i in range(n):
        x = v[i]
        finite = np.isfinite(x)
        cont = finite & live
        if cont.any():
            dt = t[i] - t[i - 1]
            dx = (x - x_hat) / dt
            dx_new = dx_hat + _alpha(d_cutoff, dt) * (dx - dx_hat)
            a = _alpha(min_cutoff + beta * np.abs(dx_new), dt)
            x_new = x_hat + a * (x - x_hat)
            x_hat = np.where(cont, x_new, x)
            dx_hat = np.where(cont, dx_new, 0.0)
        else:
            x_hat = x.copy()
            dx_hat = np.zeros(c)
        live = finite
        out[i] = np.where(finite, x_hat, np.nan)
    return out


def _kalman_rts(v: np.ndarray, t: np.ndarray, q, r) -> np.ndarray:
    """Constant-velocity Kalman filter + RTS smoother, per channel, restarting after NaN gaps."""
    n, c = v.shape
    r2 = r * r
    finite = np.isfinite(v)
    xf, vf, f00, f01, f11 = (np.zeros((n, c)) for _ in range(5))       # filtered
    xp, vp, p00, p01, p11 = (np.zeros((n, c)) for _ in range(5))       # predicted
    dts = np.r_[0.0, np.diff(t)]
    init_v = q * 0.25                    # velocity variance at a (re)start: 0.25 s of process noise
    live = np.zeros(c, bool)
    x, vel = np.zeros(c), np.zeros(c)
    a, b, d = np.zeros(c), np.zeros(c), np.zeros(c)
    for i in range(n):
        z = v[i]
        fin = finite[i]
        dt = dts[i]
        cont = fin & live
        # predict
        xq = x + dt * vel
        a_p = a + 2 * dt * b + dt * dt * d + q * dt ** 3 / 3
        b_p = b + dt * d + q * dt * dt / 2
        d_p = d + q * dt
        # (re)start where the channel comes back
        xq = np.where(cont, xq, np.where(fin, z, 0.0))
        vq = np.where(cont, vel, 0.0)
        a_p = np.where(cont, a_p, r2 * 1e6)
        b_p = np.where(cont, b_p, 0.0)
        d_p = np.where(cont, d_p, init_v)
        xp[i], vp[i], p00[i], p01[i], p11[i] = xq, vq, a_p, b_p, d_p
        # update
        s = a_p + r2
        k0, k1 = a_p / s, b_p / s
        innov = np.where(fin, z - xq, 0.0)
        x = xq + k0 * innov
        vel = vq + k1 * innov
        a = (1 - k0) * a_p
        b = (1 - k0) * b_p
        d = d_p - k1 * b_p
        xf[i], vf[i], f00[i], f01[i], f11[i] = x, vel, a, b, d
        live = fin
    # RTS backward pass (means only: the gain needs filtered and predicted covariances)
    xs, vs = xf.copy(), vf.copy()
    for i in range(n - 2, -1, -1):
        link = finite[i] & finite[i + 1]
        if not link.any():
            continue
        dt = dts[i + 1]
        # G = Pf F^T Pp^-1
        m00, m01 = f00[i] + dt * f01[i], f01[i]
        m10, m11 = f01[i] + dt * f11[i], f11[i]
        pa, pb, pd = p00[i + 1], p01[i + 1], p11[i + 1]
        det = pa * pd - pb * pb
        g00 = (m00 * pd - m01 * pb) / det
        g01 = (m01 * pa - m00 * pb) / det
        g10 = (m10 * pd - m11 * pb) / det
        g11 = (m11 * pa - m10 * pb) / det
        ex = xs[i + 1] - xp[i + 1]
        ev = vs[i + 1] - vp[i + 1]
        xs[i] = np.where(link, xf[i] + g00 * ex + g01 * ev, xf[i])
        vs[i] = np.where(link, vf[i] + g10 * ex + g11 * ev, vf[i])
    return np.where(finite, xs, np.nan)


def smooth(values, times, names, method: str = "oneeuro", **params) -> np.ndarray:
    """Filtered copy of ``values`` (N, C) sampled at ``times`` (N,) seconds; ``names`` (C,)."""
    if method not in FILTERS:
        raise InputError(f"unknown filter {method!r}; choose one of {FILTERS}")
    v = np.asarray(values, np.float64)
    t = np.asarray(times, np.float64)
    names = list(names)
    if v.ndim != 2 or t.shape != (len(v),) or len(names) != v.shape[1]:
        raise InputError(f"smooth: values (N, C), times (N,) and names (C,) do not match: "
                         f"{v.shape}, {t.shape}, {len(names)}")
    if not np.isfinite(t).all() or (np.diff(t) <= 0).any():
        raise InputError("smooth: times must be finite and strictly increasing")
    p = _params(method, params)
    if method == "none" or len(v) == 0:
        return v.copy()
    strength = np.array([p["strength"] * p.get(f"{channel_class(n)}_strength", 1.0) for n in names])
    off = strength == 0                           # strength 0: that channel is left as tracked
    s = np.where(off, 1.0, strength)
    with np.errstate(invalid="ignore", over="ignore"):
        if method == "oneeuro":
            args = (_per_channel(names, p, "min_cutoff") / s, _per_channel(names, p, "beta") / s,
                    p["d_cutoff"])
            out = _one_euro(v, t, *args)
            if p["zero_lag"]:                     # forward-backward: the lags cancel (offline bakes)
                out = _one_euro(out[::-1], -t[::-1], *args)[::-1]
        else:
            out = _kalman_rts(v, t, _per_channel(names, p, "process_noise"),
                              _per_channel(names, p, "measurement_noise") * s)
        out = _keep_extrema(v, out, _per_channel(names, p, "peak_prominence") * s)
    out[:, off] = v[:, off]
    return out


def jitter(values) -> float:
    """Mean |second difference| over all finite triples of consecutive samples (per channel)."""
    v = np.asarray(values, np.float64)
    if v.ndim == 1:
        v = v[:, None]
    if len(v) < 3:
        return 0.0
    d2 = v[2:] - 2 * v[1:-1] + v[:-2]
    d2 = d2[np.isfinite(d2)]
    return float(np.abs(d2).mean()) if d2.size else 0.0


def lag(raw, filtered, max_lag: int = 5) -> float:
    """Delay (frames, > 0 = filtered behind raw) at the cross-correlation peak, variance-weighted
    over channels, with parabolic sub-frame refinement; only fully finite rows are used."""
    a = np.asarray(raw, np.float64)
    b = np.asarray(filtered, np.float64)
    if a.ndim == 1:
        a, b = a[:, None], b[:, None]
    lags, weights = [], []
    for k in range(a.shape[1]):
        ok = np.isfinite(a[:, k]) & np.isfinite(b[:, k])
        x, y = a[ok, k] - a[ok, k].mean(), b[ok, k] - b[ok, k].mean()
        if len(x) < 2 * max_lag + 3 or x.std() == 0:
            continue
        shifts = np.arange(-max_lag, max_lag + 1)
        cc = np.array([np.dot(x[max(0, -s):len(x) - max(0, s)], y[max(0, s):len(y) - max(0, -s)])
                       / (len(x) - abs(s)) for s in shifts])
        j = int(np.argmax(cc))
        frac = 0.0
        if 0 < j < len(cc) - 1:
            den = cc[j - 1] - 2 * cc[j] + cc[j + 1]
            frac = 0.5 * (cc[j - 1] - cc[j + 1]) / den if den < 0 else 0.0
        lags.append(shifts[j] + frac)
        weights.append(x.var())
    return float(np.average(lags, weights=weights)) if lags else 0.0


def peaks(values, prominence: float = 0.1, min_height: float = 0.2, reach: int = 3) -> list[int]:
    """Frames of the prominent maxima of a 1-D curve: the max of ``reach`` frames each side, at least
    ``min_height`` and ``prominence`` above the lowest sample on each side (a syllable's jaw peak)."""
    x = np.asarray(values, np.float64)
    out = []
    for i in range(reach, len(x) - reach):
        w = x[i - reach:i + reach + 1]
        if np.isfinite(w).all() and x[i] == w.max() and x[i] >= min_height \
                and x[i] - w[:reach].min() >= prominence and x[i] - w[reach + 1:].min() >= prominence:
            out.append(i)
    return out


def peak_retention(raw, filtered, **kw) -> list[float]:
    """For each of ``peaks(raw)``: the filtered curve's max within one frame of it / the raw peak."""
    raw, filtered = np.asarray(raw, np.float64), np.asarray(filtered, np.float64)
    return [float(np.nanmax(filtered[i - 1:i + 2]) / raw[i]) for i in peaks(raw, **kw)]


def benchmark(values, times, names, **methods) -> dict:
    """``{method: {"jitter_reduction", "lag_frames", "jaw_peak_retention" (min over jawOpen's
    peaks, None without peaks)}}`` for each filter (``methods``: name -> parameters)."""
    base = jitter(values)
    names = list(names)
    out = {}
    for method in methods or {m: {} for m in FILTERS if m != "none"}:
        f = smooth(values, times, names, method, **(methods.get(method) or {}))
        kept = peak_retention(np.asarray(values)[:, names.index("jawOpen")],
                              f[:, names.index("jawOpen")]) if "jawOpen" in names else []
        out[method] = {"jitter_reduction": 1 - jitter(f) / base if base else 0.0, "lag_frames": lag(values, f),
                       "jaw_peak_retention": min(kept) if kept else None}
    return out


if __name__ == "__main__":     # run as mimic.addon.filters with a TRACKS.json argument
    import sys

    from ..channels import ARKIT_52
    from ..io.tracks import load
    tracks = load(sys.argv[1])
    dense = tracks.dense(tracks.main_track())
    coeff = dense["coefficients"].astype(np.float64)
    keep = np.isfinite(coeff).any(axis=0)
    names = [n for n, k in zip(ARKIT_52, keep) if k]
    for method, result in benchmark(coeff[:, keep], tracks.times, names).items():
        kept = result["jaw_peak_retention"]
        print(f"{method:8s} jitter -{100 * result['jitter_reduction']:.0f} %  lag {result['lag_frames']:.2f} frames"
              f"  jaw peaks kept {'-' if kept is None else f'{100 * kept:.0f} %'}")
