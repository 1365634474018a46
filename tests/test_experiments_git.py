"""git: the experiments' one git helper (repository, HEAD, committed files, a file or a tree at a commit)."""

from __future__ import annotations

import io
import os
import subprocess
import tarfile
from pathlib import Path

import pytest

from sb3_qtopt.experiments import git


def run_git(repo: Path, *args: str) -> str:
    """``git -C repo ARGS`` with a test identity, for the tests that build repositories; its stripped output."""
    command = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@e.org", "-c", "commit.gpgsign=false"]
    return subprocess.run([*command, *args], check=True, capture_output=True, text=True).stdout.strip()


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    """A repository with ``a.txt`` and ``pkg/b.txt`` in its one commit."""
    root = tmp_path / "repo"
    (root / "pkg").mkdir(parents=True)
    (root / "a.txt").write_text("a\n")
    (root / "pkg" / "b.txt").write_text("b\n")
    run_git(root, "init", "-q")
    run_git(root, "add", ".")
    run_git(root, "commit", "-q", "-m", "first")
    return root


def test_toplevel_and_head(repo: Path, tmp_path: Path) -> None:
    assert git.toplevel(str(repo / "pkg")) == os.path.realpath(repo)
    outside = tmp_path / "outside"
    outside.mkdir()
    assert git.toplevel(str(outside)) is None
    assert git.toplevel(str(tmp_path / "missing")) is None
    head = run_git(repo, "rev-parse", "HEAD")
    assert git.head_commit(str(repo)) == head and len(head) == 40
    with pytest.raises(subprocess.CalledProcessError):
        git.head_commit(str(outside))


def test_file_status_of_committed_modified_staged_and_untracked_files(repo: Path, tmp_path: Path) -> None:
    first = run_git(repo, "rev-parse", "HEAD")
    (repo / "pkg" / "b.txt").write_text("b2\n")
    run_git(repo, "commit", "-q", "-am", "second")
    second = run_git(repo, "rev-parse", "HEAD")
    a, b = git.file_status(str(repo / "a.txt")), git.file_status(str(repo / "pkg" / "b.txt"))
    assert a == git.FileStatus(os.path.realpath(repo), "a.txt", True, "", first) and a.committed
    assert b is not None and b.relative == os.path.join("pkg", "b.txt") and b.commit == second and b.committed
    (repo / "a.txt").write_text("changed\n")
    modified = git.file_status(str(repo / "a.txt"))
    assert modified is not None and modified.tracked and modified.changes == "M a.txt" and not modified.committed
    assert git.changes(str(repo), "a.txt") == "M a.txt" and git.changes(str(repo), "pkg") == ""
    (repo / "new.txt").write_text("new\n")
    untracked = git.file_status(str(repo / "new.txt"))
    assert untracked is not None and not untracked.tracked and not untracked.commit and not untracked.committed
    run_git(repo, "add", "new.txt")
    staged = git.file_status(str(repo / "new.txt"))
    assert staged is not None and staged.tracked and staged.changes.startswith("A") and not staged.committed
    (tmp_path / "elsewhere.txt").write_text("x\n")
    assert git.file_status(str(tmp_path / "elsewhere.txt")) is None


def test_show_and_archive_give_the_files_as_a_commit_holds_them(repo: Path) -> None:
    first = run_git(repo, "rev-parse", "HEAD")
    (repo / "pkg" / "b.txt").write_text("b2\n")
    run_git(repo, "commit", "-q", "-am", "second")
    assert git.show(str(repo), first, "pkg/b.txt") == "b\n"
    assert git.show(str(repo), "HEAD", "pkg/b.txt") == "b2\n"
    assert git.show(str(repo), first, "missing.txt") is None
    assert git.show(str(repo), "0" * 40, "a.txt") is None
    with tarfile.open(fileobj=io.BytesIO(git.archive(str(repo), first, "pkg"))) as tar:
        names = [m.name for m in tar.getmembers() if m.isfile()]
        member = tar.extractfile("pkg/b.txt")
        assert names == ["pkg/b.txt"] and member is not None and member.read() == b"b\n"
    with pytest.raises(subprocess.CalledProcessError):
        git.archive(str(repo), first, "no-such-folder")


def test_without_a_git_program_provenance_is_uncommitted(repo: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A machine without git records "uncommitted" code instead of failing (sweep.code_provenance)."""
    from sb3_qtopt.experiments import sweep

    monkeypatch.setenv("PATH", str(tmp_path / "no-programs-here"))
    assert git.toplevel(str(repo)) is None
    assert sweep.code_provenance(str(tmp_path))[0] == "uncommitted"
