"""training/finetune_curve.py reads each run's exported settings and reports the selected post-processing.

* ``run_variant`` takes the seqdev figures of the option the run selected (not the best or the first);
* the report lists every run and the change at each doubling of the renders.
"""
from __future__ import annotations

import json

import pytest

pytest.importorskip("torch")


def _cfg(renders: int, dev_active: float, seq_active: float) -> dict:
    sel = {"personalise=False,smoothing=none": {"personalise": False, "smoothing": [1.0], "mae": 0.5, "mae_active": 0.01},
           "personalise=True,smoothing=3-tap": {"personalise": True, "smoothing": [1.0, 2.0, 1.0], "mae": 0.06,
                                                "mae_active": seq_active}}
    return {"render_train": renders, "personalise": True, "smoothing": [1.0, 2.0, 1.0], "postprocess_selection": sel,
            "postprocess_selected_on": "2 rendered seqdev sequences",
            "metrics": {"dev_mae": 0.07, "dev_mae_active": dev_active, "dev_pretrained_mae": 0.071,
                        "dev_pretrained_mae_active": 0.3}}


def test_runs_are_read_and_reported(tmp_path, monkeypatch):
    from training import finetune_curve as F
    monkeypatch.setattr(F, "RUNS", tmp_path)
    figures = {"renders25": (374, 0.29, 0.23), "renders50": (748, 0.28, 0.22), "renders100": (1497, 0.27, 0.215)}
    for name, (n, dev, seq) in figures.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "mimic_expression.json").write_text(json.dumps(_cfg(n, dev, seq)))
    rows = {name: F.run_variant(name, []) for name in figures}       # cached: nothing is trained
    assert rows["renders50"]["seqdev"] == (0.06, 0.22)
    assert rows["renders100"]["dev"] == (0.07, 0.27)
    text = F.report(rows)
    assert text.startswith("<!-- finetune -->") and text.rstrip().endswith("<!-- /finetune -->")
    assert "| first 50 % of the fit renders | 748 | 0.0700 / 0.280 | 0.0600 / 0.220 |" in text
    assert "748: -0.010 / -0.010, 1497: -0.010 / -0.005" in text
