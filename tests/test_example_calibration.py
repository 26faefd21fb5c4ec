"""examples/calibrate_lobovsky.ipynb runs (at its small resolution) and shows its figures."""
from helpers import execute_example


def test_notebook_executes_and_shows_its_figures(monkeypatch):
    execute_example("calibrate_lobovsky", 2, monkeypatch)
