"""The quarter-car reproduction on one case: its report, figures and errors."""

import jax.numpy as jnp
import pytest

import vehpc as vp
from vehpc import _gpc, _montecarlo
from vehpc.studies import _quarter_car, quarter_car_problem, reproduce_quarter_car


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
    # The error row: SMC, gPC, MEgPC (elements), MEgPC re-solved (elements).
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


def test_the_fan_solves_gpcs_batch(monkeypatch):
    """The study's fan of sampled trajectories solves one batch of the size
    gPC P=3 solves its padded nodes in, so that it reuses gPC's compiled solve
    (a default Monte Carlo batch of fewer samples is 64: a program of its own).
    The batch sizes are recorded as the solves are called, compiled or not."""
    batches = {"gpc": [], "fan": []}

    def recording(module, name):
        solve = module.solve_ensemble

        def record(problem, columns, **kwargs):
            batches[name].append((columns[0].shape[0], kwargs.get("reduce")))
            return solve(problem, columns, **kwargs)

        monkeypatch.setattr(module, "solve_ensemble", record)

    recording(_gpc, "gpc")
    recording(_montecarlo, "fan")
    problem = quarter_car_problem("step", "uniform", "table2")
    vp.gpc(problem, order=3)
    fan = _quarter_car._fan(problem)
    assert batches["gpc"] == [(16, None)]
    assert batches["fan"] == batches["gpc"]
    assert fan.trajectories.shape == (_quarter_car.FAN_SAMPLES, problem.ts.shape[0], 4)


def _rows(text: str, heading: str) -> list[list[str]]:
    """The cells of the markdown table under `## heading...`."""
    block = text.split(f"## {heading}", 1)[1].split("\n## ", 1)[0]
    lines = [line for line in block.splitlines() if line.startswith("|")][2:]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines]


@pytest.mark.slow
def test_reproduce_roll_yaw_small(tmp_path):
    pytest.importorskip("matplotlib")
    from vehpc.studies import reproduce_roll_yaw

    report = reproduce_roll_yaw(tmp_path, n_mc=20)
    assert (tmp_path / "report.md").read_text() == report.markdown == str(report)
    assert len(report.figures) == 3
    assert all(path.stat().st_size > 10_000 for path in report.figures)
    errors = {
        (r[0], r[1]): (float(r[2]), float(r[3]))
        for r in _rows(report.markdown, "Errors of the roll angle")
    }
    for law in ("uniform", "normal"):
        # Against the study's tensor Gauss P = 9 reference: adaptive MEgPC is
        # far closer than gPC P = 3 (measured 20x or more), which is closer
        # than 20 Monte Carlo runs.
        me, pc, smc = (errors[(law, m)] for m in ("MEgPC", "gPC", "SMC"))
        assert me[0] < pc[0] / 10 < smc[0] / 10 and me[1] < pc[1] / 10


@pytest.mark.slow
def test_reproduce_obstacle_small(tmp_path):
    pytest.importorskip("matplotlib")
    pytest.importorskip("mujoco")
    from vehpc.studies import reproduce_obstacle

    report = reproduce_obstacle(tmp_path, n_mc=10)
    assert (tmp_path / "report.md").read_text() == report.markdown == str(report)
    assert len(report.figures) == 4
    assert all(path.stat().st_size > 10_000 for path in report.figures)
    rows = _rows(report.markdown, "gPC (P = 3) against Monte Carlo")
    # Two scenarios x three outputs x two rules, every entry a finite number.
    assert len(rows) == 12
    assert {(r[0], r[2]) for r in rows} == {
        (s, rule) for s in ("1", "2") for rule in ("ecm", "gauss")
    }
    assert all(float(c) >= 0 and float(c) < float("inf") for r in rows for c in r[3:])


@pytest.mark.slow
def test_rollover_studies_small(tmp_path):
    """Every method's row, and FORM's design point on the event's boundary: the
    true model there peaks at |LTR| = 1. The design study's Newton steps reach
    the target, and its gradient matches central differences of FORM."""
    pytest.importorskip("matplotlib")
    from vehpc.studies import rollover_design, rollover_event, rollover_probability

    # One batch size for importance sampling, subset simulation's first level
    # and Monte Carlo: one compilation of the solve for the three.
    report = rollover_probability(
        tmp_path, n_mc=200, n_subset=200, n_importance=200, n_surrogate=4096, order=2
    )
    rows = {r[0]: r for r in _rows(report.markdown, "P(max |LTR| >= 1)")}
    assert set(rows) == {
        "FORM",
        "importance sampling",
        "subset simulation",
        "gPC P=2 surrogate",
        "Monte Carlo",
    }
    for row in rows.values():
        assert 0.0 <= float(row[1]) < 0.05
    assert len(report.figures) == 2
    beta = float(report.markdown.split("beta = ", 1)[1].split()[0])
    event = rollover_event()
    f = vp.form(event, tol=1e-6)
    assert float(f.beta) == pytest.approx(beta, abs=1e-4)
    assert abs(float(event.limit_state(jnp.asarray(f.design_point)[None])[0])) < 1e-5

    # The design study (in the same test: it reuses the compiled FORM).
    design = rollover_design(tmp_path / "design", n_mc=200)
    checks = {r[0]: r[1] for r in _rows(design.markdown, "Checks at the optimum")}
    steps = _rows(design.markdown, "Newton steps")
    # Newton met the target: Phi(-beta) = 1e-3 at the last step.
    assert float(steps[-1][3]) == pytest.approx(1e-3, rel=1e-4)
    exact = float(checks["d beta / d k, reliability_index"])
    central = float(checks["d beta / d k, central difference of FORM (h = 200)"])
    # FORM converges to 1e-8 in beta: the difference quotient's own error is
    # ~1e-8 / 200 = 5e-11 against a slope of ~3e-5.
    assert exact == pytest.approx(central, rel=1e-3)


@pytest.mark.slow
def test_ride_comfort_study_small(tmp_path):
    """Six road modes (17 inputs): Monte Carlo's 1000 runs and gPC's least
    squares agree on the mean weighted acceleration within 2% (Monte Carlo's
    standard error is about 0.6% of it) and on its std within 10%."""
    from vehpc.studies import ride_comfort

    report = ride_comfort(tmp_path, n_mc=1000, n_terms=6)
    rows = _rows(report.markdown, "Weighted RMS")
    assert [r[0] for r in rows] == ["Monte Carlo", "gPC (35 terms)"]
    assert int(rows[1][1]) == 70
    mean_ratio, std_ratio = float(rows[1][4]), float(rows[1][5])
    assert abs(mean_ratio - 1) < 0.02 and abs(std_ratio - 1) < 0.1
    assert 0.1 < float(rows[0][2]) < 1.0  # m/s^2: a class C road at 20 m/s
