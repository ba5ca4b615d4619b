"""benchmarks/plot_curves.py: several learning curves on one plot, cut at a common budget."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("plot_curves", ROOT / "benchmarks" / "plot_curves.py")
plot_curves = importlib.util.module_from_spec(spec)
spec.loader.exec_module(plot_curves)

HEADER = "step,episodes,eval_return,eval_return_std,eval_length,wall_s,steps_per_s\n"


def write_curve(path: Path, rows) -> Path:
    path.write_text(HEADER + "".join(f"{s},1,{r},{d},10,1.0,1.0\n" for s, r, d in rows))
    return path


def test_curves_cut_at_budget(tmp_path):
    a = write_curve(tmp_path / "a.csv", [(10, 1.0, 0.5), (20, 3.0, 0.5), (30, 9.0, 1.0)])
    c = plot_curves.read_curve(a, until=20)
    assert c["step"].tolist() == [10.0, 20.0] and c["eval_return"].tolist() == [1.0, 3.0]
    b = write_curve(tmp_path / "b.csv", [(10, 2.0, 0.1)])
    out = tmp_path / "cmp.png"
    assert plot_curves.main([str(out), f"lisan={a}", f"dan={b}", "--until", "20"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_arguments(tmp_path):
    a = write_curve(tmp_path / "a.csv", [(10, 1.0, 0.5)])
    with pytest.raises(SystemExit, match="no evaluations up to 5"):
        plot_curves.main([str(tmp_path / "x.png"), f"a={a}", "--until", "5"])
    with pytest.raises(SystemExit):
        plot_curves.main([str(tmp_path / "x.png"), str(a)])  # no LABEL=


def test_an_existing_plot_is_kept_unless_forced(tmp_path):
    a = write_curve(tmp_path / "a.csv", [(10, 1.0, 0.5), (20, 3.0, 0.5)])
    out = tmp_path / "mine.png"
    out.write_bytes(b"a user's file")
    with pytest.raises(SystemExit, match="exists: give --force"):
        plot_curves.main([str(out), f"a={a}"])
    assert out.read_bytes() == b"a user's file"
    assert plot_curves.main([str(out), f"a={a}", "--force"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
