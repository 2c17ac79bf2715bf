"""experiments/gpu/e2e_table.py: the ablation table's per-length success and intervals from hand-made chains."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[2] / "experiments" / "gpu"))
import e2e_table  # noqa: E402


def _run(completed):
    c = np.asarray(completed)
    return {"avg_len": float(c.mean()), "avg_len_ci95": [float(c.mean()) - 0.1, float(c.mean()) + 0.1],
            "completed": c.tolist()}


def test_success_at_length_and_its_interval():
    p, h = e2e_table.success_with_ci(np.array([0, 1, 2, 5]), 1)
    assert p == 0.75 and np.isclose(h, 1.96 * np.sqrt(0.75 * 0.25 / 4))
    assert e2e_table.success_with_ci(np.array([0, 1, 2, 5]), 5) == (0.25, 1.96 * np.sqrt(0.25 * 0.75 / 4))
    assert e2e_table.success_with_ci(np.zeros(10, int), 1) == (0.0, 0.0)


def test_table_rows_in_ablation_order_and_plots(tmp_path, monkeypatch, capsys):
    runs = {"full": _run([0, 1, 2, 5]), "bc": _run([0, 0, 0, 1]), "mystery": _run([3, 3])}
    lines = e2e_table.table(runs).splitlines()
    assert [ln.split("|")[1].strip() for ln in lines[2:]] == ["`bc`", "`full`", "`mystery`"]
    full = lines[3].split("|")
    assert full[5].strip() == "2.000 (1.900–2.100)"
    assert full[6].strip() == "75.0 ± 42.4" and full[10].strip() == "25.0 ± 42.4"
    summary, more = tmp_path / "e2e_summary.json", tmp_path / "more.json"
    summary.write_text(json.dumps({"runs": {k: runs[k] for k in ("full", "bc")}}))
    more.write_text(json.dumps({"runs": {"mystery": runs["mystery"]}}))
    for name in runs:
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.jsonl").write_text(
            "\n".join(json.dumps({"step": s, "split": "train", "arm": 1.0 / s, "gripper": 0.5}) for s in (1, 2, 3)))
    monkeypatch.setattr(sys, "argv", ["e2e_table.py", str(summary), str(more), "--plot", str(tmp_path / "a.png"),
                                      "--losses", str(tmp_path), str(tmp_path / "l.png")])
    e2e_table.main()
    assert (tmp_path / "a.png").stat().st_size > 1000 and (tmp_path / "l.png").stat().st_size > 1000
    assert "`mystery`" in capsys.readouterr().out
    monkeypatch.setattr(sys, "argv", ["e2e_table.py", str(summary), str(summary)])
    with pytest.raises(SystemExit, match="already in an earlier summary"):
        e2e_table.main()
