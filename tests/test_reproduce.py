"""``python -m launch reproduce --quick`` produces every figure and table (the CI smoke run).

Real runtime episodes (world and agents as processes over Zenoh), the quick
grids of the analyses; about 2-3 minutes on 2 cores. It checks the pipeline,
not the paper's numbers (those are in results/RESULTS.md from a full run).
"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

FIGURES = [
    "fig3", "fig3_continuous",
    "fig4_cuf_trajectories", "fig5_cuf_distances", "fig5_cuf_formation_error",
    "fig4_reference_trajectories", "fig5_reference_distances",
    "fig6_infinite_trajectories", "fig7_infinite_distances", "fig7_infinite_formation_error",
    "fig6_reference_trajectories", "fig7_reference_distances",
    "batch_pentagon-cuf", "batch_pentagon-infinite", "lam_sweep",
    "fig8_mpc_compare", "fig8b_runtime",
    "fig9_trajectories", "fig9_distances", "fig9_formation_error",
    "pi_check",
]
GIFS = ["anim_pentagon-cuf", "anim_pentagon-to-line"]   # viewing.animate
TABLES = ["batch-pentagon-cuf", "batch-pentagon-infinite", "lam-sweep-lam1"]


def test_reproduce_quick_writes_every_figure_and_table(tmp_path):
    out = tmp_path / "results"
    proc = subprocess.run([sys.executable, "-m", "launch", "reproduce", "--quick", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in FIGURES:
        png = out / "figures" / f"{name}.png"
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for name in GIFS:
        assert (out / "figures" / f"{name}.gif").read_bytes()[:6] == b"GIF89a", name
    for name in TABLES:
        for ext in ("md", "csv", "json"):
            assert (out / "tables" / f"{name}.{ext}").stat().st_size > 0, f"{name}.{ext}"
    text = (out / "RESULTS.md").read_text(encoding="utf-8")
    assert "missing" not in text and "failed" not in text.lower()
    for name in FIGURES:
        assert f"figures/{name}.png" in text, name
    for heading in ("Figs. 4-5", "Figs. 6-7", "The λ question", "Fig. 3", "Fig. 8", "Fig. 9"):
        assert heading in text
