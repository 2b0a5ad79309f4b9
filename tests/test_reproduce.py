"""The quarter-car reproduction on one case: its report, figures and errors."""

import pytest

from vehpc.studies import reproduce_quarter_car


@pytest.mark.slow
def test_reproduce_quarter_car_one_case(tmp_path):
    pytest.importorskip("matplotlib")
    report = reproduce_quarter_car(
        tmp_path, n_mc=200, variants=("stiff",), roads=("step",), laws=("uniform",)
    )
    assert (tmp_path / "report.md").read_text().strip() == report.markdown.strip()
    for name in (
        "stiff_fan_x1.png",
        "stiff_std_x1_step_uniform.png",
        "stiff_sobol.png",
    ):
        assert (tmp_path / name).stat().st_size > 10_000
    text = report.markdown
    assert "MEgPC/gPC" in text and "1.585" in text and "191.96" in text
    # The error row: SMC, gPC, MEgPC (elements), MEgPC eqs 25-27 (elements).
    row = next(
        line
        for line in text.splitlines()
        if line.startswith("| step | uniform |") and "(" in line
    )
    cells = [c.strip() for c in row.strip("|").split("|")][2:]
    smc, pc = (float(c) for c in cells[:2])
    me = float(cells[2].split()[0])
    # 200 random samples: the std's relative standard error is ~1/sqrt(2n) = 5%
    # at each time; its largest deviation over 501 correlated times stays below
    # 4 of those.
    assert 0.0 < smc < 0.2
    # MEgPC against the order-11 Gauss reference: measured 5e-6 of the peak.
    # gPC P=3 is 8e-3 off.
    assert me < 1e-4 and me < pc / 10
