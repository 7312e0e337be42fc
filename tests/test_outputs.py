"""The output rule of every command that writes (formation_jax.outputs): a new folder, or
one this same command wrote before (its .formation-jax marker); anything else is refused
with one sentence naming what is there and --overwrite, the foreign file untouched; a
file is never replaced by a folder; folders and files get the umask's modes."""

import io
import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from formation_jax.cli import main
from formation_jax.feedback import Feedback
from formation_jax.cli.main import interrupted_message
from formation_jax.config import ConfigError
from formation_jax.outputs import MARKER, check_folder, marker_command, open_folder, write_folder
from helpers import one_line_refusal

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
SHORT = (CONFIGS / "design1_case1.toml").read_text().replace("t_final = 1000.0", "t_final = 50.0")  # as test_cli


def foreign_folder(path: Path) -> Path:
    path.mkdir()
    (path / "notes.tex").write_text("my notes")
    return path / "notes.tex"


def mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


@pytest.fixture
def umask027():
    old = os.umask(0o027)
    yield
    os.umask(old)


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "d1.toml"
    p.write_text(SHORT)
    return p


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, cfg):
    out = tmp_path_factory.mktemp("runs") / "d1"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 0
    return out


# ------------------------------------------------------------------ the rule itself
def test_marker_names_the_command_and_the_version(run_dir):
    doc = json.loads((run_dir / MARKER).read_text())
    assert doc["command"] == "run" and doc["version"] == __import__("formation_jax").__version__
    assert marker_command(run_dir) == "run"


@pytest.mark.unit
def test_write_folder_rule(tmp_path):
    f = foreign_folder(tmp_path / "x")
    with pytest.raises(ConfigError, match=r"holds 1 entry \(notes.tex\) not written by formation-jax run; .*--overwrite"):
        write_folder(tmp_path / "x", lambda t: (t / "a").write_text("1"), "run")
    assert f.read_text() == "my notes"
    write_folder(tmp_path / "x", lambda t: (t / "a").write_text("1"), "run", overwrite=True)
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == [MARKER, "a"]
    with pytest.raises(ConfigError, match="is a folder written by formation-jax run; give a new folder or pass --overwrite"):
        write_folder(tmp_path / "x", lambda t: None, "compare")
    (tmp_path / "file").write_text("data")
    for overwrite in (False, True):  # never a file replaced by a folder
        with pytest.raises(ConfigError, match="is a file; give a folder path"):
            write_folder(tmp_path / "file", lambda t: None, "run", overwrite=overwrite)
    assert (tmp_path / "file").read_text() == "data"

    def boom(t):
        (t / "half").write_text("half")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        write_folder(tmp_path / "new", boom, "run")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "x"]  # nothing half-written
    (tmp_path / "empty").mkdir()  # an empty folder holds nothing to lose
    write_folder(tmp_path / "empty", lambda t: None, "run")
    assert marker_command(tmp_path / "empty") == "run"


@pytest.mark.unit
def test_open_folder_of_a_study(tmp_path):
    f = foreign_folder(tmp_path / "s")
    with pytest.raises(ConfigError, match="not written by formation-jax montecarlo"):
        open_folder(tmp_path / "s", "montecarlo")
    assert f.read_text() == "my notes"
    open_folder(tmp_path / "s", "montecarlo", overwrite=True)  # discards what was there
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == [MARKER]
    (tmp_path / "s" / "chunks").mkdir()
    open_folder(tmp_path / "s", "montecarlo")  # its own: kept (resumed)
    assert (tmp_path / "s" / "chunks").is_dir()
    with pytest.raises(ConfigError, match="is a folder written by formation-jax montecarlo"):
        check_folder(tmp_path / "s", "sweep")


@pytest.mark.unit
def test_modes_follow_the_umask(tmp_path, umask027):
    write_folder(tmp_path / "x", lambda t: (t / "a.txt").write_text("1"), "run")
    assert mode(tmp_path / "x") == 0o750 and mode(tmp_path / "x" / "a.txt") == 0o640


# ------------------------------------------------------------------ each command
def test_run(tmp_path, cfg, capsys, umask027):
    f = foreign_folder(tmp_path / "runs")
    code = main(["run", str(cfg), "--out", str(tmp_path / "runs"), "--quiet"])
    one_line_refusal(capsys, code, f"--out {tmp_path / 'runs'} holds 1 entry (notes.tex)", "--overwrite")
    assert f.read_text() == "my notes" and sorted(p.name for p in f.parent.iterdir()) == ["notes.tex"]
    (tmp_path / "afile.txt").write_text("data")
    code = main(["run", str(cfg), "--out", str(tmp_path / "afile.txt"), "--quiet", "--overwrite"])
    one_line_refusal(capsys, code, "is a file; give a folder path")
    assert (tmp_path / "afile.txt").read_text() == "data"
    out = tmp_path / "new"
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--no-plots"]) == 0
    assert mode(out) == 0o750 and mode(out / "trajectory.nc") == 0o640 and mode(out / "metrics.json") == 0o640
    (out / "metrics.json").write_text("{}")
    assert main(["run", str(cfg), "--out", str(out), "--quiet", "--no-plots"]) == 0  # its own: replaced
    assert json.loads((out / "metrics.json").read_text())["solver"]["success"] is True
    assert main(["run", str(cfg), "--out", str(tmp_path / "runs"), "--quiet", "--no-plots", "--overwrite"]) == 0
    assert not f.exists() and marker_command(tmp_path / "runs") == "run"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_study_folder_is_not_replaced_by_a_run(tmp_path, cfg, capsys):
    study = tmp_path / "mc"
    open_folder(study, "montecarlo")
    (study / "chunks").mkdir()
    code = main(["run", str(cfg), "--out", str(study), "--quiet"])
    one_line_refusal(capsys, code, "is a folder written by formation-jax montecarlo")
    assert (study / "chunks").is_dir()


def test_reproduce(tmp_path, cfg, capsys, umask027):
    cdir = tmp_path / "configs"
    cdir.mkdir()
    shutil.copy(cfg, cdir / "d1.toml")
    f = foreign_folder(tmp_path / "thesis")
    code = main(["reproduce", "--configs", str(cdir), "--out", str(tmp_path / "thesis"), "--quiet"])
    one_line_refusal(capsys, code, "not written by formation-jax reproduce", "--overwrite")
    assert f.read_text() == "my notes"
    (tmp_path / "afile").write_text("data")
    code = main(["reproduce", "--configs", str(cdir), "--out", str(tmp_path / "afile"), "--quiet"])
    one_line_refusal(capsys, code, "is a file")
    out = tmp_path / "repro"
    for _ in range(2):  # the second replaces the first (its own)
        assert main(["reproduce", "--configs", str(cdir), "--out", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "d1", "summary.md"]
    assert marker_command(out) == "reproduce" and marker_command(out / "d1") == "reproduce"
    assert mode(out) == mode(out / "d1") == 0o750 and mode(out / "summary.md") == 0o640
    assert "d1/north_east.png" in (out / "summary.md").read_text()
    code = main(["run", str(cfg), "--out", str(out / "d1"), "--quiet"])  # a case folder belongs to reproduce
    one_line_refusal(capsys, code, "is a folder written by formation-jax reproduce")


def test_compare(tmp_path, run_dir, capsys, umask027):
    other = tmp_path / "d1b"
    shutil.copytree(run_dir, other)
    f = foreign_folder(tmp_path / "cmp")
    code = main(["compare", str(run_dir), str(other), "--out", str(tmp_path / "cmp")])
    one_line_refusal(capsys, code, "not written by formation-jax compare", "--overwrite")
    assert f.read_text() == "my notes"
    (tmp_path / "cmp.md").write_text("data")
    one_line_refusal(capsys, main(["compare", str(run_dir), str(other), "--out", str(tmp_path / "cmp.md")]), "is a file")
    code = main(["compare", str(run_dir), str(other), "--out", str(run_dir)])  # a run folder is not compare's
    one_line_refusal(capsys, code, "is a folder written by formation-jax run")
    out = tmp_path / "c"
    for _ in range(2):
        assert main(["compare", str(run_dir), str(other), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "compare.md", "errors.png", "north_east.png", "speeds.png"])
    assert mode(out) == 0o750 and mode(out / "compare.md") == 0o640 and mode(out / "errors.png") == 0o640


def test_plot_out(tmp_path, run_dir, capsys):
    f = foreign_folder(tmp_path / "figs")
    one_line_refusal(capsys, main(["plot", str(run_dir), "--out", str(tmp_path / "figs")]), "not written by formation-jax plot")
    assert f.read_text() == "my notes"
    (tmp_path / "afile").write_text("data")
    one_line_refusal(capsys, main(["plot", str(run_dir), "--out", str(tmp_path / "afile")]), "is a file")
    out = tmp_path / "p"
    assert main(["plot", str(run_dir), "--out", str(out)]) == 0
    assert main(["plot", str(run_dir), "--out", str(out), "--only", "errors"]) == 0  # its own: replaced
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "errors.png"]
    assert main(["plot", str(run_dir), "--out", str(tmp_path / "figs"), "--overwrite", "--only", "speeds"]) == 0
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == [MARKER, "speeds.png"]


def test_animate_out(tmp_path, run_dir, capsys, umask027):
    mine = tmp_path / "mine.gif"
    mine.write_bytes(b"GIF89a not really")
    args = ["animate", str(run_dir), "--stride", "10"]
    one_line_refusal(capsys, main(args + ["--out", str(mine)]), "is a file not written by formation-jax animate", "--overwrite")
    assert mine.read_bytes() == b"GIF89a not really"
    (tmp_path / "dir.gif").mkdir()
    one_line_refusal(capsys, main(args + ["--out", str(tmp_path / "dir.gif"), "--overwrite"]), "is a folder; give a file name")
    out = tmp_path / "a.gif"
    for _ in range(2):  # the second replaces the first (it carries the signature)
        assert main(args + ["--out", str(out)]) == 0
    assert mode(out) == 0o640
    from PIL import Image

    with Image.open(out) as im:
        assert im.n_frames == len(range(0, 51, 10))
    assert main(args + ["--out", str(mine), "--overwrite"]) == 0
    assert mine.read_bytes()[:6] == b"GIF89a" and len(mine.read_bytes()) > 1000


def test_stiffness_json(tmp_path, cfg, capsys):
    (tmp_path / "report.json").write_text('{"mine": 1}')
    code = main(["stiffness", str(cfg), "--samples", "2", "--json", str(tmp_path / "report.json")])
    one_line_refusal(capsys, code, "--json", "is a file not written by formation-jax stiffness", "--overwrite")
    assert (tmp_path / "report.json").read_text() == '{"mine": 1}'
    code = main(["stiffness", str(cfg), "--samples", "2", "--json", str(tmp_path)])
    one_line_refusal(capsys, code, "is a folder; give a file name")


@pytest.mark.slow
def test_stiffness_json_replaces_its_own_file(tmp_path, cfg):
    js = tmp_path / "s.json"
    for _ in range(2):  # the second replaces the first (its own)
        assert main(["stiffness", str(cfg), "--samples", "2", "--json", str(js)]) == 0
    rep = json.loads(js.read_text())
    assert rep["written_by"].startswith("formation-jax stiffness ") and len(rep["times"]) == 2


@pytest.mark.unit
@pytest.mark.parametrize("command", ["sensitivity", "tune"])
def test_gradient_commands_refuse_before_solving(tmp_path, capsys, command):
    args = [command, str(CONFIGS / "design1_case1.toml"), "--metric", "sync_energy", "--wrt", "gains.potential.a"]
    f = foreign_folder(tmp_path / "o")
    one_line_refusal(capsys, main(args + ["--out", str(tmp_path / "o")]), f"not written by formation-jax {command}")
    assert f.read_text() == "my notes"
    (tmp_path / "afile").write_text("data")
    one_line_refusal(capsys, main(args + ["--out", str(tmp_path / "afile")]), "is a file")
    one_line_refusal(capsys, main(args + ["--out", str(tmp_path / "n"), "--set", "gains.potential.aa=1"]),
                     "gains.potential.aa is not a known key")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "o"]


def test_sensitivity_replaces_its_own_folder(tmp_path, monkeypatch, capsys):
    """The writing path of `sensitivity` (the library call replaced by a fixed result:
    its numbers are tested in test_sensitivity_cli.py)."""
    import formation_jax.experiments.sensitivity as S

    class Result:
        metric, value, n, mode, warnings, wall_time_s = "sync_energy", 2.0, 0, "forward", [], 0.1

        def rows(self):
            return [{"path": "gains.potential.a", "index": "", "value": 3000.0, "gradient": 1e-3, "elasticity": 1.5}]

        def to_json(self):
            return {"metric": self.metric, "value": self.value}

    seen = []
    monkeypatch.setattr(S, "sensitivity", lambda sc, *a, **k: seen.append(sc.design.potential.a) or Result())
    args = ["sensitivity", str(CONFIGS / "design1_case1.toml"), "--metric", "sync_energy", "--wrt", "gains.potential.a",
            "--set", "gains.potential.a=4000"]
    out = tmp_path / "s"
    for _ in range(2):
        assert main(args + ["--out", str(out)]) == 0
    assert float(seen[0]) == 4000.0  # --set reached the scenario
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "sensitivity.csv", "sensitivity.json", "tornado.png"]
    assert marker_command(out) == "sensitivity"


def test_montecarlo_and_sweep_refuse_other_outputs(tmp_path, run_dir, capsys):
    study = CONFIGS / "studies" / "design1_blackout.toml"
    for cmd, extra in (("montecarlo", ["--n", "2"]), ("sweep", ["--grid", "gains.potential.a=2000:4000:2"]),
                       ("worst", ["--metric", "min_distance", "--budget", "2"])):
        code = main([cmd, str(study), *extra, "--out", str(run_dir), "--quiet"])
        one_line_refusal(capsys, code, "is a folder written by formation-jax run", "--overwrite")
        (tmp_path / "afile").write_text("data")
        one_line_refusal(capsys, main([cmd, str(study), *extra, "--out", str(tmp_path / "afile"), "--quiet"]), "is a file")
    assert marker_command(run_dir) == "run" and (run_dir / "trajectory.nc").is_file()


# ------------------------------------------------------------------ help, validation, messages
def test_help_imports_no_jax():
    code = (
        "import sys\nfrom formation_jax.cli import main\n"
        "for c in [None, 'run', 'reproduce', 'validate', 'show', 'plot', 'compare', 'animate', 'stiffness',"
        " 'montecarlo', 'sweep', 'worst', 'sensitivity', 'tune']:\n"
        "    try:\n        main(['--help'] if c is None else [c, '--help'])\n    except SystemExit as e:\n"
        "        assert e.code == 0\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'numpy', 'equinox', 'matplotlib'))\n"
        "assert not bad, bad\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "formation-jax tune" in r.stdout


@pytest.mark.unit
@pytest.mark.parametrize("command", ["run", "reproduce", "validate", "show", "plot", "compare", "animate", "stiffness",
                                     "montecarlo", "sweep", "worst", "sensitivity", "tune"])
def test_every_option_has_help_and_tune_shows_its_default(command):
    from formation_jax.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices[command]
    assert sub.description and "example:" in sub.epilog
    for action in sub._actions:
        assert action.help, (command, action.dest)
    if command == "tune":
        assert "(default 4)" in next(a for a in sub._actions if a.dest == "n").help
        assert next(a for a in sub._actions if a.dest == "n").default == 4


@pytest.mark.unit
@pytest.mark.parametrize("samples", ["0", "-3"])
def test_stiffness_samples_must_be_positive(samples, capsys):
    code = main(["stiffness", str(CONFIGS / "design1_case1.toml"), "--samples", samples])
    one_line_refusal(capsys, code, f"--samples = {samples} must be a whole number of at least 1")


@pytest.mark.unit
def test_tune_learning_rate_must_be_positive(tmp_path, capsys):
    code = main(["tune", str(CONFIGS / "design1_case1.toml"), "--metric", "sync_energy", "--wrt", "gains.potential.a",
                 "--lr", "-1", "--out", str(tmp_path / "t")])
    one_line_refusal(capsys, code, "--lr = -1.0 must be a positive finite learning rate")
    assert not (tmp_path / "t").exists()


@pytest.mark.unit
def test_validate_a_folder(tmp_path, capsys):
    d = tmp_path / "cfgs"
    d.mkdir()
    (d / "a.toml").write_text(SHORT)
    (d / "b.toml").write_text(SHORT.replace('case = "D1-1"', 'case = "D1-1b"'))
    assert main(["validate", str(d)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in out] == [str(d / "a.toml"), str(d / "b.toml")]
    (tmp_path / "empty").mkdir()
    one_line_refusal(capsys, main(["validate", str(tmp_path / "empty")]), "is a folder with no *.toml configs")


@pytest.mark.unit
def test_reproduce_only_names_no_config(capsys, tmp_path):
    code = main(["reproduce", "--only", "design9", "--out", str(tmp_path / "r")])
    err = one_line_refusal(capsys, code, "--only 'design9': no config name in", "contains it; the names are design1_blackout, design1_case1")
    assert "design3_case1" in err and not (tmp_path / "r").exists()


@pytest.mark.unit
def test_interrupt_message_is_true_for_the_command():
    from types import SimpleNamespace as A

    assert "finished chunks are kept in runs/mc" in interrupted_message(A(command="montecarlo", out="runs/mc"))
    assert interrupted_message(A(command="run", out="x")) == "interrupted; nothing was written (outputs appear whole, at the end)"
    assert "chunks" not in interrupted_message(A(command="reproduce", out="x"))


@pytest.mark.unit
def test_feedback_phase_lines_only_when_enabled(capsys):
    s = io.StringIO()
    with Feedback(True, s).phase("solving D1-1") as ph:
        ph.update("writing the outputs: 1 figure (north_east.png)")
    text = s.getvalue()
    assert "writing the outputs: 1 figure (north_east.png) ... 0 s\n" in text and text.startswith("\r")
    s = io.StringIO()
    with Feedback(False, s).phase("solving") as ph:
        ph.update("x")
    assert s.getvalue() == ""
    from types import SimpleNamespace

    assert Feedback.for_args(SimpleNamespace(quiet=False)).enabled is False  # pytest's streams are no terminal


@pytest.mark.unit
def test_solving_bar_postfix_before_and_after_the_first_block(capsys):
    """The worst-case search notes its phase on the bar; a note given before the first block
    (while compiling) appears once the bar exists, and a silent bar takes notes too."""
    from formation_jax.feedback import Solving

    Solving(False, 10, 0, "worst", "design1").postfix("initial, best 1")  # silent: no error, no output
    assert capsys.readouterr().err == ""
    bar = Solving("always", 10, 0, "worst", "design1")
    bar.postfix("initial, best 15.03")
    bar.update(4)
    bar.postfix("cma, best 15")
    bar.update(6)
    bar.close()
    err = capsys.readouterr().err
    assert "compiling the Design 1 solve" in err and "compiled and solved the first 4 scenarios" in err
    assert "initial, best 15.03" in err and "cma, best 15" in err and "10/10" in err
