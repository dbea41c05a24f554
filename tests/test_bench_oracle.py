"""The benchmark report shows the IoU ceiling (``iou_oracle_mean``) beside the tracking IoU."""

from transfer4d.bench import report


def test_summary_has_the_iou_ceiling_beside_the_iou():
    rows = [
        {"name": "s1", "status": "ok", "iou_mean": 0.72, "iou_oracle_mean": 0.80, "iou_vs_oracle": 0.9},
        {"name": "s2", "status": "ok", "iou_mean": 0.90, "iou_oracle_mean": 0.90, "iou_vs_oracle": 1.0},
    ]
    text = report.summary_markdown(rows, {"suite": "x"}, [])
    lines = text.splitlines()
    iou = next(i for i, line in enumerate(lines) if line.startswith("| tracking IoU (mean over frames) |"))
    assert lines[iou + 1].startswith("| tracking IoU ceiling") and "| 0.850 | 0.850 | 2 |" in lines[iou + 1]
    assert lines[iou + 2].startswith("| tracking IoU ÷ that ceiling | 0.950 |")
    header = next(line for line in lines if line.startswith("| sequence |"))
    cells = [c.strip() for c in header.strip("|").split("|")]
    assert cells[cells.index("IoU") + 1] == "IoU ceil"
    assert "| s1 | ok |" in text and "| 0.720 | 0.800 |" in text
    assert "IoU ceil (`iou_oracle_mean`)" in text
    cols = report.CSV_COLUMNS
    assert cols.index("iou_oracle_mean") == cols.index("iou_mean") + 1 and "iou_vs_oracle" in cols
