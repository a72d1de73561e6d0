"""The one output-directory mechanism (issue 21's ``--out`` cases): every bad target is one
line naming ``--out``, exit code 2, refused before any work, nothing left behind; ``--force``
replaces only a directory backlash-mpc wrote, never a system path or a mount point."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import pytest

import backlash_mpc.workflow.output as output
import backlash_mpc.workflow.runner as runner
from backlash_mpc.cli import main
from backlash_mpc.workflow.output import (
    MARKER,
    OutputError,
    OutputExistsError,
    atomic_directory,
    check_output_directory,
    write_with_fallback,
)
from plants import TINY_TOML

TINY = TINY_TOML


@pytest.fixture
def scenario(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    return path


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if a run starts: a bad --out must be refused before any work."""

    def refuse(*_args: Any, **_kwargs: Any) -> Any:
        raise AssertionError("the run started although --out is unusable")

    monkeypatch.setattr(runner, "run_scenario", refuse)
    import backlash_mpc.workflow.experiments as experiments

    monkeypatch.setattr(experiments, "run_experiments", refuse)


def _entries(directory: Path) -> set[str]:
    return {p.name for p in directory.iterdir()}


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("backlash-mpc: error: --out") or err.startswith("backlash-mpc: error: "), err
    return err


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> str:
    assert main(argv) == 2
    err = _one_error_line(capsys)
    for needle in needles:
        assert needle in err, err
    return err


@pytest.mark.parametrize("command", ["simulate", "reproduce"])
def test_out_below_a_file_is_refused_before_the_run(
    tmp_path: Path, scenario: Path, no_work: None, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    (tmp_path / "afile").write_text("x", encoding="utf-8")
    before = _entries(tmp_path)
    argv = [
        command,
        *([str(scenario)] if command == "simulate" else ["--quick"]),
        "--out",
        f"{tmp_path}/afile/sub",
    ]
    _refused(capsys, argv, "--out", "afile is not a directory")
    assert _entries(tmp_path) == before


def test_out_in_a_virtual_file_system_is_refused(
    scenario: Path, no_work: None, capsys: pytest.CaptureFixture[str]
) -> None:
    _refused(capsys, ["simulate", str(scenario), "--out", "/proc/x"], "--out /proc/x", "system directory")
    assert not os.path.lexists("/proc/x")


@pytest.mark.parametrize("target", ["/proc", "/", "/usr", "/tmp", str(Path.home())])
def test_force_never_replaces_a_system_directory(
    scenario: Path, no_work: None, capsys: pytest.CaptureFixture[str], target: str
) -> None:
    before = set(os.listdir("/"))
    _refused(capsys, ["simulate", str(scenario), "--out", target, "--force"], "system directory")
    assert set(os.listdir("/")) == before  # nothing moved aside, no results directory left in /
    assert os.path.isdir(target)


def test_too_long_a_name_is_refused(
    tmp_path: Path, scenario: Path, no_work: None, capsys: pytest.CaptureFixture[str]
) -> None:
    before = _entries(tmp_path)
    _refused(capsys, ["simulate", str(scenario), "--out", str(tmp_path / ("x" * 300))], "--out", "too long")
    assert _entries(tmp_path) == before


def test_the_current_directory_is_refused_even_with_force(
    tmp_path: Path,
    scenario: Path,
    no_work: None,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    work = tmp_path / "work"
    work.mkdir()
    (work / MARKER).write_text("", encoding="utf-8")  # even one this tool wrote
    monkeypatch.chdir(work)
    for target in (".", str(tmp_path)):
        _refused(capsys, ["simulate", str(scenario), "--out", target, "--force"], "current directory")
    assert _entries(work) == {MARKER} and _entries(tmp_path) == {"work", "tiny.toml"}


def test_force_replaces_only_a_directory_this_tool_wrote(
    tmp_path: Path, scenario: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work", encoding="utf-8")
    _refused(
        capsys,
        ["simulate", str(scenario), "--out", str(mine), "--force"],
        "only a directory backlash-mpc wrote",
    )
    assert _entries(mine) == {"thesis.tex"}
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 0
    assert (out / MARKER).is_file()
    assert main(["simulate", str(scenario), "--out", str(out), "--force"]) == 0  # its own: replaced
    assert _entries(tmp_path) == {"mine", "out", "tiny.toml"}


def test_a_mount_point_or_a_symbolic_link_is_never_replaced(
    tmp_path: Path,
    scenario: Path,
    no_work: None,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    mounted = tmp_path / "mounted"
    mounted.mkdir()
    (mounted / MARKER).write_text("", encoding="utf-8")
    real_ismount = os.path.ismount
    monkeypatch.setattr(os.path, "ismount", lambda p: Path(p) == mounted or real_ismount(p))
    _refused(capsys, ["simulate", str(scenario), "--out", str(mounted), "--force"], "mount point")
    link = tmp_path / "link"
    link.symlink_to(mounted)
    _refused(capsys, ["simulate", str(scenario), "--out", str(link), "--force"], "symbolic link")
    assert _entries(mounted) == {MARKER}


def test_a_parent_the_system_will_not_write_is_refused_before_the_run(
    tmp_path: Path,
    scenario: Path,
    no_work: None,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    locked = tmp_path / "locked"
    locked.mkdir()
    real = tempfile.mkdtemp

    def mkdtemp(*args: Any, dir: Any = None, **kwargs: Any) -> str:  # noqa: A002 - tempfile's name
        if dir is not None and Path(dir) == locked:
            raise PermissionError(13, "Permission denied")
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(output.tempfile, "mkdtemp", mkdtemp)
    _refused(capsys, ["simulate", str(scenario), "--out", str(locked / "out")], "--out", "Permission denied")
    assert _entries(locked) == set()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into any directory")
def test_a_read_only_parent_is_refused_before_the_run(
    tmp_path: Path, scenario: Path, no_work: None, capsys: pytest.CaptureFixture[str]
) -> None:
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    try:
        _refused(capsys, ["simulate", str(scenario), "--out", str(locked / "out")], "--out", "cannot create")
    finally:
        locked.chmod(0o700)


def test_a_nul_character_or_an_empty_name_is_refused() -> None:
    for bad in ("a\0b", "", "  "):
        with pytest.raises(OutputError, match="--out"):
            check_output_directory(bad)


def test_a_failed_write_leaves_nothing_and_says_where(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(OutputError, match=r"--out .*out: writing the results failed \(No space left"):
        with atomic_directory(out) as tmp:
            (tmp / "a.txt").write_text("half", encoding="utf-8")
            raise OSError(28, "No space left on device")
    assert _entries(tmp_path) == set()
    with pytest.raises(OutputExistsError):  # a non-empty directory without --force
        (tmp_path / "busy").mkdir()
        (tmp_path / "busy" / "f").write_text("", encoding="utf-8")
        check_output_directory(tmp_path / "busy")


def test_a_record_that_cannot_be_written_in_place_is_kept_next_to_it(tmp_path: Path) -> None:
    out = tmp_path / "out"
    calls: list[Path] = []

    def write(directory: Path) -> list[Path]:
        calls.append(directory)
        if len(calls) == 1:  # the target's file system fails once (full, removed, read-only)
            raise OSError(28, "No space left on device")
        (directory / "record.csv").write_text("k,y\n0,1\n", encoding="utf-8")
        return [directory / "record.csv"]

    with pytest.raises(OutputError) as info:
        write_with_fallback(out, False, write)
    fallback = calls[1]
    assert f"the run's record was kept in {fallback}" in str(info.value)
    assert (
        fallback.parent == tmp_path and (fallback / "record.csv").is_file() and (fallback / MARKER).is_file()
    )
    assert not out.exists() and not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]
