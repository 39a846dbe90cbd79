"""``python -m experiments.reproduce --quick`` produces every figure and table (the CI smoke run).

Real runtime episodes (world and agents as processes over Zenoh), the quick
grids of the analyses; a few minutes on 2 cores (its duration: docs/benchmarks.md §1). It checks the pipeline,
not the paper's numbers (those are in results/RESULTS.md from a full run).
"""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

FIGURES = [
    "fig3", "fig3_continuous",
    "fig4_cuf_trajectories", "fig5_cuf_distances", "fig5_cuf_formation_error",
    "fig4_reference_trajectories", "fig5_reference_distances",
    "fig6_infinite_trajectories", "fig7_infinite_distances", "fig7_infinite_formation_error",
    "fig6_reference_trajectories", "fig7_reference_distances",
    "batch_pentagon-cuf", "batch_pentagon-infinite", "lam_sweep",
    "fig8_mpc_compare", "fig8b_runtime",
    "fig9_trajectories", "fig9_distances", "fig9_formation_error",
    "pi_check", "fig3_lam1", "fig3_continuous_lam1", "is_check", "sweep",
]
GIFS = ["anim_pentagon-cuf", "anim_pentagon-to-line"]   # viewing.animate
TABLES = ["batch-pentagon-cuf", "batch-pentagon-infinite", "lam-sweep-lam1", "batch-pentagon-cuf-lam1", "pi-states"]


def test_reproduce_quick_writes_every_figure_and_table(tmp_path):
    out = tmp_path / "results"
    proc = subprocess.run([sys.executable, "-m", "experiments.reproduce", "--quick", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=1800)   # a hang guard; CI figure: docs/benchmarks.md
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
    missing = re.findall(r"figure (\S+) not produced", text)
    assert all(m.endswith("_lam1") for m in missing), missing   # --quick skips only λ = 1 repeats
    assert "failed" not in text.lower()
    for name in FIGURES:
        assert f"figures/{name}.png" in text, name
    for heading in ("Figs. 4-5", "Figs. 6-7", "The λ question", "Fig. 3", "Fig. 8", "Fig. 9",
                    "λ = 100 (paper) and λ = 1, side by side", "When does the enhancement pay?",
                    "The CUF terminal update"):
        assert heading in text


def test_results_are_the_template_filled_from_data_and_say_what_did_not_run(tmp_path):
    from experiments import reproduce
    r = reproduce.Reproduction(tmp_path, reproduce.Settings.make(True, None, 1), lambda m: None)
    path = reproduce.write_results(r, 1.0)
    text = path.read_text(encoding="utf-8")
    assert "$" not in text                                  # every placeholder filled
    assert text.count("not run") >= 6                       # verdicts of figures without data
    assert "No figure was measured at both λ" in text
    template = reproduce.TEMPLATE.read_text(encoding="utf-8")
    for word in ("**reproduces**", "does not reproduce", "10/10", "0/10"):   # findings live in data, not prose
        assert word not in template


def test_the_verdict_rules_follow_the_numbers():
    from experiments import reproduce
    good = {"success_rate": 1.0, "successes": 10, "episodes": 10, "time_to_formation_q": [30, 35, 40],
            "formation_error_final_q": [0.3, 0.4, 0.5]}
    none = dict(good, success_rate=0.0, successes=0, time_to_formation_q=None)
    assert reproduce.v_success(good, none)[0] is True
    assert reproduce.v_success(none, none)[0] is False
    assert reproduce.v_success(None)[0] is None
