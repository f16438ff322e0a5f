"""Learning for ``exprgen`` (seed thesis ch. 6), numpy only (runs inside Blender).

- ``retrieve``: the thesis's retrieval step: each human bank entry gets the character library pose
  of the same perceptual class (all poses where the class has none) nearest in *normalised*
  geometric feature space (each side divided by its own per-feature *reach*, ``single_reach``: how
  far single controls move it, so a character's full mouth opening meets a human's full opening
  whatever their proportions).
- ``character_classes``: the character-side critic: each library pose is labelled with the class of
  the nearest class centroid of the human bank in normalised feature space (self-labelled from
  geometry; a FER network fails on stylised faces).
- ``MLPRegressor``: one tanh hidden layer, Adam (or plain SGD), MSE, early stopping on a held-out
  10 %, deterministic given ``seed``; ``to_dict``/``from_dict`` store it in an npz.
- ``CMLP``: the thesis's primary -> secondary network: (M + N) / 2 tanh hidden units (rounded up),
  mini-batches of 10, learning rate 0.005, plain SGD, MSE, on (primary, secondary) pose pairs.
- ``LinearRegressor``: ridge least squares, the linear baseline.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping

import numpy as np

BANK = "trained/exprgen_human_bank"


def load_bank(path: str | Path | None = None) -> dict[str, np.ndarray]:
    """The human expression bank (``models/trained/exprgen_human_bank.npz``; model card beside it)."""
    if path is None:
        from ... import runtime  # noqa: PLC0415
        path = runtime.data_file(BANK)
    with np.load(path, allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


def feature_scale(features, q: float = 95.0, floor: float = 1e-6) -> np.ndarray:
    """(F,) per-feature spread: the ``q``-th percentile of |value| over the rows (NaN ignored)."""
    f = np.abs(np.asarray(features, np.float64))
    s = np.nanpercentile(f, q, axis=0) if np.isfinite(f).any() else np.ones(f.shape[1])
    return np.maximum(np.nan_to_num(s, nan=1.0), floor).astype(np.float32)


def single_reach(features, values, floor: float = 1e-6) -> np.ndarray:
    """(F,) how far single controls move each feature: the largest |feature| over the poses that differ
    from the neutral pose 0 in one control only (``values``: (P, C) the poses' control values;
    ``features``: (P, F) relative to pose 0; NaN ignored). Both sides of the match are divided by
    their reach (the human's: each of the 52 coefficients alone on ICT's average face,
    ``features.coefficient_reach``), so a character's strongest single mouth opener at full meets
    a human's full jaw opening, whatever the poses' mixture statistics. ``feature_scale`` (a
    percentile over all poses) is used when the library has no single-control pose."""
    from .library import single_control_rows  # noqa: PLC0415
    rows = sorted({r for rs in single_control_rows(np.asarray(values)).values() for r in rs})
    f = np.asarray(features, np.float64)
    if not rows:
        return feature_scale(f, floor=floor)
    with np.errstate(all="ignore"):
        s = np.nanmax(np.abs(f[rows]), 0) if np.isfinite(f[rows]).any() else np.ones(f.shape[1])
    return np.maximum(np.nan_to_num(s, nan=floor), floor).astype(np.float32)


def _normalised(features, scale) -> np.ndarray:
    return np.nan_to_num(np.asarray(features, np.float64) / np.asarray(scale, np.float64), nan=0.0)


def _nearest(a: np.ndarray, b: np.ndarray, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """For each row of ``a`` the index of the nearest row of ``b`` and the squared distance."""
    bb = (b * b).sum(1)
    idx = np.empty(len(a), np.int64)
    dist = np.empty(len(a))
    for s in range(0, len(a), chunk):
        x = a[s:s + chunk]
        d = (x * x).sum(1)[:, None] - 2 * x @ b.T + bb[None]
        idx[s:s + chunk] = np.argmin(d, 1)
        dist[s:s + chunk] = np.maximum(d[np.arange(len(x)), idx[s:s + chunk]], 0)
    return idx, dist


def retrieve(human_feats, human_classes, lib_feats, lib_classes, scale_h, scale_c,
             return_distance: bool = False):
    """(N,) int64 index into the library for each of the N human entries: the pose with the same
    class (every pose when the library has none of that class) whose normalised features
    ``lib_feats / scale_c`` are nearest (Euclidean) to ``human_feats / scale_h``. NaN features
    count as 0 (no difference). ``return_distance``: also the (N,) Euclidean distances."""
    h = _normalised(human_feats, scale_h)
    c = _normalised(lib_feats, scale_c)
    hc = np.asarray(human_classes).reshape(-1)
    lc = np.asarray(lib_classes).reshape(-1)
    if len(hc) != len(h) or len(lc) != len(c):
        raise ValueError("one class per row is needed on both sides")
    out = np.empty(len(h), np.int64)
    dist = np.empty(len(h))
    for k in np.unique(hc):
        rows = np.flatnonzero(hc == k)
        cand = np.flatnonzero(lc == k)
        if not len(cand):
            cand = np.arange(len(c))
        i, d = _nearest(h[rows], c[cand])
        out[rows] = cand[i]
        dist[rows] = np.sqrt(d)
    return (out, dist) if return_distance else out


def class_centroids(bank: Mapping, n_classes: int | None = None, scale=None) -> tuple[np.ndarray, np.ndarray]:
    """(centroids (K, F) of the bank's features divided by ``scale`` per class, present (K,) bool);
    ``scale`` defaults to the human reach (``features.coefficient_reach``)."""
    if scale is None:
        from .features import coefficient_reach  # noqa: PLC0415
        scale = coefficient_reach()
    f = _normalised(bank["features"], scale)
    cls = np.asarray(bank["classes"]).astype(np.int64)
    k = n_classes or (len(bank["class_names"]) if "class_names" in bank else int(cls.max()) + 1)
    cent = np.zeros((k, f.shape[1]))
    present = np.zeros(k, bool)
    for i in range(k):
        m = cls == i
        if m.any():
            cent[i], present[i] = f[m].mean(0), True
    return cent, present


def character_classes(lib_feats_normalised, bank: Mapping, mask=None, scale=None) -> np.ndarray:
    """(P,) int8 class of each library pose (features relative to the character's neutral, already
    divided by the character's reach, ``single_reach``): the class of the nearest class centroid of the
    human bank's features divided by the human reach (``bank``: ``features``, ``classes``, ``class_names``).
    ``mask`` ((F,) bool): compare on those features only (a face without a mouth: not on the mouth's).
    ``scale``: the bank side's normalisation (default: the human reach)."""
    cent, present = class_centroids(bank, scale=scale)
    x = _normalised(lib_feats_normalised, 1.0)
    if mask is not None:
        m = np.asarray(mask, bool)
        cent, x = cent * m, x * m
    d = ((x[:, None, :] - cent[None]) ** 2).sum(2)
    d[:, ~present] = np.inf
    return np.argmin(d, 1).astype(np.int8)


# -- regressors ------------------------------------------------------------------------------
class MLPRegressor:
    """y = W2 tanh(W1 x + b1) + b2 on standardised inputs / outputs (``standardise``), MSE.

    ``fit`` trains with mini-batches (``optimizer`` "adam" or "sgd"), holding out ``val_fraction``
    of the rows (seeded shuffle) for early stopping: the weights of the best validation loss are
    kept, training stops after ``patience`` epochs without improvement (no hold-out when fewer than
    10 rows: the training loss decides). Deterministic for a given ``seed``."""

    def __init__(self, hidden: int = 32, lr: float = 1e-2, epochs: int = 300, batch: int = 64,
                 patience: int = 20, val_fraction: float = 0.1, l2: float = 0.0, optimizer: str = "adam",
                 standardise: bool = True, seed: int = 0):
        if optimizer not in ("adam", "sgd"):
            raise ValueError(f"optimizer must be 'adam' or 'sgd', not {optimizer!r}")
        self.hidden, self.lr, self.epochs, self.batch = int(hidden), float(lr), int(epochs), int(batch)
        self.patience, self.val_fraction, self.l2 = int(patience), float(val_fraction), float(l2)
        self.optimizer, self.standardise, self.seed = optimizer, bool(standardise), int(seed)
        self.params: dict[str, np.ndarray] | None = None
        self.history: list[tuple[float, float]] = []

    # configuration kept by to_dict
    def config(self) -> dict:
        return {"hidden": self.hidden, "lr": self.lr, "epochs": self.epochs, "batch": self.batch,
                "patience": self.patience, "val_fraction": self.val_fraction, "l2": self.l2,
                "optimizer": self.optimizer, "standardise": self.standardise, "seed": self.seed}

    def _forward(self, p, x):
        h = np.tanh(x @ p["w1"] + p["b1"])
        return h, h @ p["w2"] + p["b2"]

    def fit(self, x, y, epochs: int | None = None, verbose: bool = False) -> "MLPRegressor":
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        if x.ndim == 1:
            x = x[:, None]
        if y.ndim == 1:
            y = y[:, None]
        if len(x) != len(y) or not len(x):
            raise ValueError(f"x and y need the same (non-zero) number of rows: {x.shape}, {y.shape}")
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise ValueError("x and y must be finite")
        rng = np.random.default_rng(self.seed)
        order = rng.permutation(len(x))
        n_val = int(round(self.val_fraction * len(x))) if len(x) >= 10 else 0
        val, tr = order[:n_val], order[n_val:]
        if self.standardise:
            xm, xs = x[tr].mean(0), x[tr].std(0)
            ym, ys = y[tr].mean(0), y[tr].std(0)
            xs[xs < 1e-8], ys[ys < 1e-8] = 1.0, 1.0
        else:
            xm, xs = np.zeros(x.shape[1]), np.ones(x.shape[1])
            ym, ys = np.zeros(y.shape[1]), np.ones(y.shape[1])
        xn, yn = (x - xm) / xs, (y - ym) / ys
        n_in, n_out, H = x.shape[1], y.shape[1], self.hidden
        p = {"w1": rng.normal(0, np.sqrt(1.0 / n_in), (n_in, H)), "b1": np.zeros(H),
             "w2": rng.normal(0, np.sqrt(1.0 / H), (H, n_out)), "b2": np.zeros(n_out)}
        m = {k: np.zeros_like(v) for k, v in p.items()}
        v2 = {k: np.zeros_like(v) for k, v in p.items()}
        b1, b2, eps, t = 0.9, 0.999, 1e-8, 0

        def loss(idx):
            return float(((self._forward(p, xn[idx])[1] - yn[idx]) ** 2).mean()) if len(idx) else np.nan

        best, best_p, stale = np.inf, {k: a.copy() for k, a in p.items()}, 0
        self.history = []
        for epoch in range(epochs or self.epochs):
            perm = tr[rng.permutation(len(tr))]
            for s in range(0, len(perm), self.batch):
                idx = perm[s:s + self.batch]
                xb, yb = xn[idx], yn[idx]
                h, out = self._forward(p, xb)
                g_out = 2.0 * (out - yb) / (len(idx) * n_out)        # d mean-squared-error
                g = {"w2": h.T @ g_out, "b2": g_out.sum(0)}
                g_h = (g_out @ p["w2"].T) * (1 - h * h)
                g["w1"], g["b1"] = xb.T @ g_h, g_h.sum(0)
                if self.l2:
                    g["w1"] = g["w1"] + self.l2 * p["w1"]
                    g["w2"] = g["w2"] + self.l2 * p["w2"]
                t += 1
                for k in p:
                    if self.optimizer == "sgd":
                        p[k] -= self.lr * g[k]
                    else:
                        m[k] = b1 * m[k] + (1 - b1) * g[k]
                        v2[k] = b2 * v2[k] + (1 - b2) * g[k] * g[k]
                        p[k] -= self.lr * (m[k] / (1 - b1 ** t)) / (np.sqrt(v2[k] / (1 - b2 ** t)) + eps)
            lt, lv = loss(tr), loss(val)
            self.history.append((lt, lv))
            score = lv if len(val) else lt
            if verbose:
                print(f"epoch {epoch}: train {lt:.5f} val {lv:.5f}")
            if not np.isfinite(score):
                break
            if score < best - 1e-9:
                best, best_p, stale = score, {k: a.copy() for k, a in p.items()}, 0
            else:
                stale += 1
                if stale >= self.patience:
                    break
        self.params = {k: a.astype(np.float32) for k, a in best_p.items()}
        self.params.update(x_mean=xm.astype(np.float32), x_std=xs.astype(np.float32),
                           y_mean=ym.astype(np.float32), y_std=ys.astype(np.float32))
        self.best_loss = best
        return self

    def predict(self, x) -> np.ndarray:
        """(N, in) -> (N, out) float32 (a single (in,) row -> (out,)); vectorised over frames."""
        if self.params is None:
            raise RuntimeError("the model is not fitted")
        p = self.params
        x = np.asarray(x, np.float32)
        single = x.ndim == 1 and p["w1"].shape[0] > 1
        xx = x[None] if single else (x[:, None] if x.ndim == 1 else x)
        xn = (xx - p["x_mean"]) / p["x_std"]
        out = (np.tanh(xn @ p["w1"] + p["b1"]) @ p["w2"] + p["b2"]) * p["y_std"] + p["y_mean"]
        return out[0] if single else out.astype(np.float32)

    def to_dict(self, prefix: str = "") -> dict[str, np.ndarray]:
        """Arrays for ``np.savez`` (keys ``prefix + name``; the configuration as a JSON string)."""
        if self.params is None:
            raise RuntimeError("the model is not fitted")
        d = {prefix + k: v for k, v in self.params.items()}
        d[prefix + "config"] = np.array(json.dumps({"class": type(self).__name__, **self.config()}))
        return d

    @classmethod
    def from_dict(cls, d: Mapping, prefix: str = "") -> "MLPRegressor":
        cfg = json.loads(str(np.asarray(d[prefix + "config"])))
        keys = ("hidden", "lr", "epochs", "batch", "patience", "val_fraction", "l2", "optimizer", "standardise", "seed")
        obj = cls.__new__(cls)
        MLPRegressor.__init__(obj, **{k: cfg[k] for k in keys if k in cfg})
        obj.params = {k: np.asarray(d[prefix + k], np.float32)
                      for k in ("w1", "b1", "w2", "b2", "x_mean", "x_std", "y_mean", "y_std")}
        return obj


def cmlp_hidden(m: int, n: int) -> int:
    """The thesis's hidden-layer size for M primary and N secondary controls: (M + N) / 2, rounded up."""
    return max(1, (int(m) + int(n) + 1) // 2)


class CMLP(MLPRegressor):
    """The thesis's primary -> secondary character network: one tanh hidden layer of (M + N) / 2
    units (``cmlp_hidden``), plain mini-batch SGD (batch 10, learning rate 0.005), MSE, trained on
    (primary (P, M), secondary (P, N)) control values of the library's pose pairs; early stopping on
    a held-out 10 %. Inputs and outputs are the raw control values (no standardisation)."""

    LR, BATCH = 0.005, 10

    def __init__(self, n_primary: int, n_secondary: int, epochs: int = 2000, patience: int = 100,
                 val_fraction: float = 0.1, seed: int = 0, **_ignored):
        super().__init__(hidden=cmlp_hidden(n_primary, n_secondary), lr=self.LR, epochs=epochs, batch=self.BATCH,
                         patience=patience, val_fraction=val_fraction, optimizer="sgd", standardise=False, seed=seed)
        self.n_primary, self.n_secondary = int(n_primary), int(n_secondary)

    def config(self) -> dict:
        return {**super().config(), "n_primary": self.n_primary, "n_secondary": self.n_secondary}

    def fit(self, primary, secondary, epochs: int | None = None, verbose: bool = False) -> "CMLP":
        x = np.asarray(primary, np.float64).reshape(len(primary), -1)
        y = np.asarray(secondary, np.float64).reshape(len(secondary), -1)
        if x.shape[1] != self.n_primary or y.shape[1] != self.n_secondary:
            raise ValueError(f"expected ({self.n_primary}, {self.n_secondary}) columns, got {x.shape[1]}, {y.shape[1]}")
        return super().fit(x, y, epochs, verbose)

    @classmethod
    def from_dict(cls, d: Mapping, prefix: str = "") -> "CMLP":
        cfg = json.loads(str(np.asarray(d[prefix + "config"])))
        obj = cls(cfg["n_primary"], cfg["n_secondary"], epochs=cfg["epochs"], patience=cfg["patience"],
                  val_fraction=cfg["val_fraction"], seed=cfg["seed"])
        base = MLPRegressor.from_dict(d, prefix)
        obj.params = base.params
        return obj


class LinearRegressor:
    """Ridge least squares y = [x, 1] W (the bias is not penalised); the linear baseline."""

    def __init__(self, l2: float = 1e-3):
        self.l2 = float(l2)
        self.coef: np.ndarray | None = None

    def fit(self, x, y) -> "LinearRegressor":
        x = np.asarray(x, np.float64).reshape(len(x), -1)
        y = np.asarray(y, np.float64).reshape(len(y), -1)
        a = np.c_[x, np.ones(len(x))]
        reg = self.l2 * np.eye(a.shape[1])
        reg[-1, -1] = 0.0
        self.coef = np.linalg.solve(a.T @ a + reg, a.T @ y).astype(np.float32)
        return self

    def predict(self, x) -> np.ndarray:
        if self.coef is None:
            raise RuntimeError("the model is not fitted")
        x = np.asarray(x, np.float32)
        x2 = x.reshape(-1, self.coef.shape[0] - 1)
        out = x2 @ self.coef[:-1] + self.coef[-1]
        return out[0] if x.ndim == 1 and x2.shape[0] == 1 and self.coef.shape[0] > 2 else out

    def to_dict(self, prefix: str = "") -> dict[str, np.ndarray]:
        return {prefix + "coef": self.coef, prefix + "config": np.array(json.dumps({"class": "LinearRegressor", "l2": self.l2}))}

    @classmethod
    def from_dict(cls, d: Mapping, prefix: str = "") -> "LinearRegressor":
        obj = cls(json.loads(str(np.asarray(d[prefix + "config"])))["l2"])
        obj.coef = np.asarray(d[prefix + "coef"], np.float32)
        return obj


__all__ = ["load_bank", "feature_scale", "single_reach", "retrieve", "class_centroids", "character_classes",
           "MLPRegressor", "CMLP", "cmlp_hidden", "LinearRegressor"]
