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

Defaults were tuned on ../shared/data/media/obama.mp4 (55 frames, 25 fps, tracked once with
``track_video``; the 51 coefficient channels that are not all NaN) and checked on
short_hamilton_clip.mp4 (main track, 91 frames, 29.97 fps). Jitter = mean |second difference|,
lag = cross-correlation peak of filtered vs raw (parabolic sub-frame, variance-weighted):

    clip / channels          method    jitter reduction   lag (frames)
    obama coefficients       oneeuro   51 %              0.40
                             kalman    52 %              0.01
    obama head rotation      oneeuro   46 %              0.18
                             kalman    55 %              0.00
    hamilton coefficients    oneeuro   58 %              0.43
                             kalman    67 %              0.00

On a steady ramp of speed s the One Euro lag is fs / (2 pi (min_cutoff + beta s)) frames, so
``min_cutoff`` = 4 Hz bounds it by 0.995 frame at 25 fps whatever the speed (40 ms at any fps).
Blink defaults keep >= 93 % of the depth of synthetic 1–3-frame blinks (One Euro; Kalman >= 97 %);
the obama blinks keep 98 % (Kalman 99.7 %). ``benchmark`` regenerates the table (this module's ``__main__``
block runs it on a tracks file given as its argument).
"""
from __future__ import annotations

import re

import numpy as np

from ..errors import InputError

FILTERS = ("oneeuro", "kalman", "none")

ONEEURO_DEFAULTS = {
    "min_cutoff": 4.0,        # Hz at rest: >= 25 / (2 pi) keeps the lag on any ramp <= 1 frame at 25 fps
    "beta": 1.0,              # Hz of extra cutoff per unit/s of speed
    "d_cutoff": 1.0,          # Hz: cutoff of the speed estimate (the paper's value)
    "blink_min_cutoff": 12.0,
    "blink_beta": 10.0,
    "pose_min_cutoff": 4.0,   # radians: same lag bound
    "pose_beta": 1.0,
}
KALMAN_DEFAULTS = {
    "process_noise": 40.0,           # acceleration spectral density, units^2 / s^3
    "measurement_noise": 0.02,       # measurement std, units
    "blink_process_noise": 200.0,
    "blink_measurement_noise": 0.005,
    "pose_process_noise": 4.0,       # rad^2 / s^3
    "pose_measurement_noise": 0.01,  # rad
}

_POSE = re.compile(r"(yaw|pitch|roll)$", re.I)


def channel_class(name: str) -> str:
    """``"blink"``, ``"pose"`` or ``""`` (coefficient) for a channel name."""
    if "blink" in name.lower():
        return "blink"
    if _POSE.search(name):
        return "pose"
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
    with np.errstate(invalid="ignore", over="ignore"):
        if method == "oneeuro":
            return _one_euro(v, t, _per_channel(names, p, "min_cutoff"), _per_channel(names, p, "beta"),
                             p["d_cutoff"])
        return _kalman_rts(v, t, _per_channel(names, p, "process_noise"),
                           _per_channel(names, p, "measurement_noise"))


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


def benchmark(values, times, names, **methods) -> dict:
    """``{method: {"jitter_reduction": fraction, "lag_frames": float}}`` for each filter."""
    base = jitter(values)
    out = {}
    for method in methods or {m: {} for m in FILTERS if m != "none"}:
        f = smooth(values, times, names, method, **(methods.get(method) or {}))
        out[method] = {"jitter_reduction": 1 - jitter(f) / base if base else 0.0, "lag_frames": lag(values, f)}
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
        print(f"{method:8s} jitter -{100 * result['jitter_reduction']:.0f} %  lag {result['lag_frames']:.2f} frames")
