"""How the Mimic network's render fine-tuning scales: a learning curve in renders and a few recipe variants.

    python training/finetune_curve.py      # ~15 min on 2 cores (+ ~25 min once for the stages 1-2 checkpoint)

Every run starts from the same stages 1-2 checkpoint (``train_mimic.py --pretrained``: analytic
pre-training + identity hint, trained once and kept in ``.cache/train_mimic/stages12.pt``) and
fine-tunes on the rendered train split like ``train_mimic.py`` does, changing one thing: the
share of the fit renders used (the first 12.5 %, 25 %, 50 %, all, by index), or the fine-tuning recipe
(twice the steps, twice the renders per batch, a higher learning rate). Every run but the one that
doubles it uses 192 renders per batch of 512, the recipe before this table chose 384 (now the
default and the committed model's). Scores: the fine-tuning
dev renders (index % 5 == 4, per frame, what ``train_mimic.py`` selects on) and the 20 rendered
``seqdev`` sequences with the track post-processing each run selects. The val sequences are not
read. Runs are cached in ``.cache/train_mimic/curve/<name>`` (delete a folder to redo it).
Writes docs/benchmarks.md between ``<!-- finetune -->`` markers.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CKPT = ROOT / ".cache" / "train_mimic" / "stages12.pt"
RUNS = ROOT / ".cache" / "train_mimic" / "curve"
B192 = ["--render-batch", "192"]            # the recipe before 384 became the default
VARIANTS = {                                  # name -> (description, extra train_mimic.py arguments)
    "renders12": ("first 12.5 % of the fit renders", ["--render-fraction", "0.125", *B192]),
    "renders25": ("first 25 % of the fit renders", ["--render-fraction", "0.25", *B192]),
    "renders50": ("first 50 % of the fit renders", ["--render-fraction", "0.5", *B192]),
    "renders100": ("all fit renders", B192),
    "steps2x": ("all, 12 fine-tuning epochs instead of 6", ["--finetune-epochs", "12", *B192]),
    "batch2x": ("all, 384 renders per batch of 512 instead of 192 (the committed recipe)", ["--render-batch", "384"]),
    "lr2.5x": ("all, fine-tuning learning rate 5e-4 instead of 2e-4", ["--finetune-lr", "5e-4", *B192]),
}


def run_variant(name: str, extra: list[str]) -> dict:
    from training import train_mimic
    out = RUNS / name
    cfg_path = out / "mimic_expression.json"
    if not cfg_path.exists():
        out.mkdir(parents=True, exist_ok=True)
        train_mimic.main(["--out", str(out), "--card", str(out / "card.md"), "--pretrained", str(CKPT), *extra])
    cfg = json.loads(cfg_path.read_text())
    chosen = next(v for v in cfg["postprocess_selection"].values()
                  if v["personalise"] == cfg["personalise"] and v["smoothing"] == cfg["smoothing"])
    m = cfg["metrics"]
    return {"renders": cfg.get("render_train"), "dev": (m["dev_mae"], m["dev_mae_active"]),
            "pretrained": (m["dev_pretrained_mae"], m["dev_pretrained_mae_active"]),
            "seqdev": (chosen["mae"], chosen["mae_active"]), "selected_on": cfg.get("postprocess_selected_on")}


def report(rows: dict) -> str:
    first = next(iter(rows.values()))
    lines = ["<!-- finetune -->", "## Fine-tuning on renders: learning curve (`python training/finetune_curve.py`)", "",
             f"Measured {time.strftime('%Y-%m-%d')}. Every run fine-tunes the same stages 1-2 checkpoint (analytic "
             "pre-training + identity hint) on the rendered train split, changing one thing. MAE all entries / MAE "
             "active entries (truth > 0.1), ARKit channels: dev renders per frame (what training selects on; before "
             f"fine-tuning: {first['pretrained'][0]:.4f} / {first['pretrained'][1]:.3f}) and the rendered seqdev "
             f"sequences ({first['selected_on']}) with the selected track post-processing. Val is not read.", "",
             "| run | fit renders | dev renders | seqdev sequences |", "|---|---:|---:|---:|"]
    for name, r in rows.items():
        lines.append(f"| {VARIANTS[name][0]} | {r['renders']} | {r['dev'][0]:.4f} / {r['dev'][1]:.3f} | "
                     f"{r['seqdev'][0]:.4f} / {r['seqdev'][1]:.3f} |")
    curve = [rows[k] for k in ("renders12", "renders25", "renders50", "renders100") if k in rows]
    if len(curve) > 1:
        steps = ", ".join(f"{b['renders']}: {b['dev'][1] - a['dev'][1]:+.3f} / {b['seqdev'][1] - a['seqdev'][1]:+.3f}"
                          for a, b in zip(curve, curve[1:]))
        lines += ["", f"Change of the active-entry MAE (dev / seqdev) at each doubling of the fit renders, to {steps}."]
    lines.append("<!-- /finetune -->")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from training.sections import section_main
    return section_main(argv, __doc__.split("\n")[0], "finetune",
                        lambda: report({name: run_variant(name, extra) for name, (_, extra) in VARIANTS.items()}))


if __name__ == "__main__":
    sys.exit(main())
