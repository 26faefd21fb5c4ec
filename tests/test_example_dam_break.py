"""examples/dam_break.ipynb runs (at its small resolution) and shows its figures."""
from helpers import execute_example


def test_notebook_executes_and_shows_its_figures(monkeypatch):
    execute_example("dam_break", 3, monkeypatch)
