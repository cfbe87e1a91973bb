"""notebooks/explore_run.ipynb runs top to bottom on a tiny run (its code cells exec'd in order in one namespace:
nbclient/ipykernel are not in the venv) and degrades gracefully without Rerun's notebook viewer; on the shared tiny run (conftest.tiny_run)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import matplotlib

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "explore_run.ipynb"


def run_notebook(path: Path) -> dict:
    nb = json.loads(path.read_text())
    assert nb["nbformat"] == 4
    namespace: dict = {"__name__": "__main__"}
    for k, cell in enumerate(c for c in nb["cells"] if c["cell_type"] == "code"):
        source = "".join(cell["source"])
        assert not any(line.lstrip().startswith(("%", "!")) for line in source.splitlines()), "no IPython magics"
        exec(compile(source, f"{path.name}[code cell {k}]", "exec"), namespace)
    return namespace


def test_notebook_executes_on_a_tiny_run(tiny_run, tmp_path, monkeypatch, capsys):
    matplotlib.use("Agg")
    run = tiny_run.dir  # the shared run: its Rerun recording is at the default <run>/exploration.rrd
    monkeypatch.setenv("DFX_RUN_DIR", str(run))
    monkeypatch.setenv("DFX_FIGURES", str(tmp_path / "fig"))
    monkeypatch.delenv("DFX_RRD", raising=False)
    ns = run_notebook(NOTEBOOK)
    assert [r["env_steps"] for r in ns["rows"]] == [0, 40, 80]
    assert ns["RRD"] == run / "exploration.rrd"
    assert "fleet/agent_0/candidates/0/e" in ns["scalars"]
    assert (tmp_path / "fig" / "learning_curves.png").stat().st_size > 10_000
    assert (tmp_path / "fig" / "exploration.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "3 metric rows" in out
    try:
        import rerun_notebook  # noqa: F401
    except ImportError:
        assert "notebook viewer is not available" in out and ns["viewer"] is None


def test_notebook_without_a_recording(tiny_run, tmp_path, monkeypatch, capsys):
    """The shared run's folder without its recording."""
    matplotlib.use("Agg")
    run = tmp_path / "run"
    shutil.copytree(tiny_run.dir, run, ignore=shutil.ignore_patterns("*.rrd"))
    assert (run / "metrics.jsonl").is_file() and not (run / "exploration.rrd").exists()
    monkeypatch.setenv("DFX_RUN_DIR", str(run))
    monkeypatch.delenv("DFX_FIGURES", raising=False)
    monkeypatch.delenv("DFX_RRD", raising=False)
    ns = run_notebook(NOTEBOOK)
    assert ns["scalars"] == {}
    assert "no recording at" in capsys.readouterr().out
