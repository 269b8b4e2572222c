"""The ``ram`` command line: instant help, bad input as one line with exit 2, no partial output."""

import os
import signal
import subprocess
import sys

import pytest

RAM = [sys.executable, "-m", "estimator.main"]


def run(*args, **kw):
    return subprocess.run([*RAM, *args], capture_output=True, text=True, timeout=120, **kw)


def test_help_imports_nothing_heavy():
    code = ("import sys; from estimator.main import build_parser; build_parser(); "
            "heavy = [m for m in ('cv2', 'build123d', 'OCP', 'reportlab', 'trimesh', 'scipy') if m in sys.modules]; "
            "print(heavy); sys.exit(1 if heavy else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout
    assert run("--help").returncode == 0
    assert "--edge-mm" in run("design", "--help").stdout


@pytest.mark.parametrize("args,needle", [
    (["--marker-mm", "100"], "quiet zone"),
    (["--marker-mm", "0"], "positive"),
    (["--edge-mm", "-1"], "positive"),
    (["--dictionary", "DICT_FOO"], "unknown dictionary"),
    (["--first-id", "245"], "do not fit"),
    (["--wall-mm", "30"], "too thick"),
    (["--bed-mm", "120x120x120"], "too small"),
    (["--bed-mm", "12x12"], "WxDxH"),
    (["--paper", "A5"], "invalid choice"),
])
def test_bad_input_one_line_exit_2_nothing_written(tmp_path, args, needle):
    out = tmp_path / "out"
    res = run("design", "--out", str(out), *args)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_unwritable_and_occupied_outputs(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    res = run("design", "--out", str(f / "sub"))
    assert res.returncode == 2 and "is a file" in res.stderr
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("precious")
    res = run("design", "--out", str(full))
    assert res.returncode == 2 and "--force" in res.stderr
    assert (full / "keep.txt").read_text() == "precious"
    res = run("design", "--out", "/proc/ram-test")
    assert res.returncode == 2 and "cannot write" in res.stderr


@pytest.mark.slow
def test_interrupt_leaves_no_partial_output(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([*RAM, "design", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    # wait until it is busy building (the first progress line; its staging folder exists), then press Ctrl-C
    first = proc.stderr.readline()
    assert first.startswith("[1/5]")
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.tmp-")]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == []


@pytest.mark.slow
def test_force_replaces_atomically(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    env = dict(os.environ)
    res = run("design", "--out", str(out), "--force", "--quiet", "--edge-mm", "80", "--marker-mm", "62",
              "--bed-mm", "300x300x300", env=env)
    assert res.returncode == 0, res.stderr
    assert not (out / "old.txt").exists() and (out / "design.yml").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_an_interrupt_inside_a_compiled_kernel_is_an_interrupt():
    """numba turns a Ctrl-C during a kernel into SystemError('... returned a result with an exception set')
    raised from the KeyboardInterrupt: main must still exit 130 (143 for SIGTERM), not report a crash."""
    from estimator.main import Terminated, _interrupt_in

    for k in (KeyboardInterrupt(), Terminated()):
        try:
            try:
                raise k
            except BaseException as inner:
                raise SystemError("CPUDispatcher returned a result with an exception set") from inner
        except SystemError as e:
            assert _interrupt_in(e) is k
    assert _interrupt_in(SystemError("a real one")) is None
