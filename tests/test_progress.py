"""Progress meters: the objects, their shorthands, and what each method reports."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import Decay

import vehpc as vp

PROBLEM = vp.Problem(Decay(), {"k": vp.Uniform(0.5, 1.5)}, jnp.linspace(0, 1, 5))
ADAPT = vp.Problem(Decay(), {"k": vp.Uniform(-1.0, 1.0)}, jnp.linspace(0.0, 5.0, 51))
SPLIT = vp.AdaptiveSplitting(1e-2, 0.5, check_every=5)


class Recorder(vp.AbstractProgressMeter):
    """Records every call in a list it shares with the test."""

    calls: list

    def start(self, label, total):
        self.calls.append(("start", label, total))
        return len(self.calls)

    def update(self, state, done, detail=""):
        self.calls.append(("update", state, done, detail))

    def close(self, state):
        self.calls.append(("close", state))


def _check_calls(calls, label, total):
    assert calls[0][:2] == ("start", label) and calls[0][2] == pytest.approx(total)
    assert calls[-1] == ("close", 1)  # the state `start` returned
    done = [c[2] for c in calls[1:-1]]
    assert all(c[0] == "update" and c[1] == 1 for c in calls[1:-1])
    assert done == sorted(done) and done[-1] == pytest.approx(total)


def test_monte_carlo_reports_each_chunk():
    calls = []
    vp.monte_carlo(
        PROBLEM, 40, key=jax.random.key(0), chunk_size=16, progress=Recorder(calls)
    )
    _check_calls(calls, "monte_carlo", 40)
    assert [c[2] for c in calls[1:-1]] == [16, 32, 40]
    assert calls[-2][3] == "40/40 samples"


@pytest.mark.parametrize("restart", ["deferred", "project"])
def test_adaptive_megpc_reports_time_reached(monkeypatch, restart):
    # Every call of the adaptive pass counts as slow (`_REPORT_EVERY`: one
    # window per call, an update after each) or fast (twice as many windows at
    # each call): the same partition and bits as without a meter.
    from vehpc._megpc import _adaptive

    split = vp.AdaptiveSplitting(1e-2, 0.5, check_every=5, restart=restart)
    silent = vp.megpc(ADAPT, 2, split)
    for every, n_updates in [(-np.inf, 10), (np.inf, 4)]:
        monkeypatch.setattr(_adaptive, "_REPORT_EVERY", every)
        calls = []
        me = vp.megpc(ADAPT, 2, split, progress=Recorder(calls))
        _check_calls(calls, "megpc", 5.0)
        assert "elements" in calls[-2][3]
        assert len(calls) - 2 >= n_updates
        assert me.split_times.tolist() == silent.split_times.tolist()
        assert me.member_steps == silent.member_steps
        np.testing.assert_array_equal(me.coefficients, silent.coefficients)


def test_bad_arguments_start_no_meter():
    calls = []
    with pytest.raises(TypeError, match="`key`"):
        vp.monte_carlo(PROBLEM, 40, key=0, progress=Recorder(calls))
    assert calls == []  # refused before any work, so nothing was started


@pytest.mark.parametrize("progress", [True, vp.TextProgressMeter(width=10)])
def test_text_meter(capsys, progress):
    vp.monte_carlo(PROBLEM, 40, key=jax.random.key(0), chunk_size=16, progress=progress)
    err = capsys.readouterr().err
    width = 30 if progress is True else 10
    assert f"monte_carlo [{'#' * width}] 100%  40/40 samples" in err
    assert "16/40 samples" in err


def test_no_meter_is_silent(capsys):
    for progress in (False, vp.NoProgressMeter()):
        vp.monte_carlo(PROBLEM, 40, key=jax.random.key(0), progress=progress)
    assert capsys.readouterr().err == ""


def test_tqdm_meter(capsys):
    pytest.importorskip("tqdm")
    vp.megpc(ADAPT, 2, SPLIT, progress=vp.TqdmProgressMeter())
    err = capsys.readouterr().err
    assert "megpc" in err and "100%" in err


@pytest.mark.parametrize("bad", [1, "text", None, vp.TextProgressMeter])
def test_bad_progress_is_refused(bad):
    with pytest.raises(TypeError, match="`progress` must be True, False or a"):
        vp.monte_carlo(PROBLEM, 40, key=jax.random.key(0), progress=bad)
    with pytest.raises(TypeError, match="`progress`"):
        vp.megpc(ADAPT, 2, SPLIT, progress=bad)


@pytest.mark.parametrize("width, error", [(0, ValueError), (2.5, TypeError)])
def test_text_meter_width_is_checked(width, error):
    with pytest.raises(error, match="`width`"):
        vp.TextProgressMeter(width=width)
