"""training/sections.py: the measurement scripts' shared command line.

* without the train renders it says how to make them and exits 2, writing nothing;
* with them it writes the built section between its markers, leaving the rest of the file alone.
"""
from __future__ import annotations


def test_section_main(tmp_path, monkeypatch, capsys):
    from training import sections
    doc = tmp_path / "bench.md"
    doc.write_text("# Benchmarks\n\nkept\n")
    section = "<!-- demo -->\n## Demo\n\nfigure 1\n<!-- /demo -->\n"
    monkeypatch.setattr(sections, "TRAIN_RENDERS", tmp_path / "missing.npz")
    assert sections.section_main(["--write", str(doc)], "demo", "demo", lambda: section) == 2
    assert "render_ict.py" in capsys.readouterr().err
    assert "figure 1" not in doc.read_text()
    (tmp_path / "train.npz").write_bytes(b"")
    monkeypatch.setattr(sections, "TRAIN_RENDERS", tmp_path / "train.npz")
    assert sections.section_main(["--write", str(doc)], "demo", "demo", lambda: section) == 0
    text = doc.read_text()
    assert "kept" in text and text.count("figure 1") == 1
