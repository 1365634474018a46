"""The git queries of the experiments: the one place that runs ``git`` (imports nothing of the package).

The registration check (:mod:`sb3_qtopt.experiments.registration`), the code snapshot of a sweep
(:mod:`sb3_qtopt.experiments.sweep`) and the report's registration at its commit
(:mod:`sb3_qtopt.experiments.report`) ask git the same few questions: the repository a path is in, its
``HEAD``, whether files are committed and unmodified, and a file (or a tree) as a commit holds it. The
callers turn the answers into their own errors.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from typing import Any


def git(folder: str, *args: str) -> subprocess.CompletedProcess[str]:
    """``git -C folder ARGS``, its output captured as text; it does not raise on a non-zero exit."""
    return subprocess.run(["git", "-C", folder, *args], capture_output=True, text=True)


def _checked(done: subprocess.CompletedProcess[Any]) -> subprocess.CompletedProcess[Any]:
    done.check_returncode()  # raises subprocess.CalledProcessError, with git's stderr
    return done


def output(folder: str, *args: str) -> str:
    """The stripped standard output of ``git -C folder ARGS``.

    :raises subprocess.CalledProcessError: git failed (e.g. ``folder`` is not in a repository).
    """
    return _checked(git(folder, *args)).stdout.strip()


def toplevel(folder: str) -> str | None:
    """The root of the work tree that ``folder`` is in (symbolic links resolved), None outside one (or where
    ``folder`` does not exist, or where no ``git`` program can be run: provenance is then "uncommitted")."""
    if not os.path.isdir(folder):
        return None
    try:
        top = git(folder, "rev-parse", "--show-toplevel")
    except OSError:  # no git on PATH
        return None
    return os.path.realpath(top.stdout.strip()) if top.returncode == 0 else None


def head_commit(repo: str) -> str:
    """The commit ``HEAD`` of the repository that ``repo`` is in.

    :raises subprocess.CalledProcessError: not a repository, or one without a commit.
    """
    return output(repo, "rev-parse", "HEAD")


def changes(repo: str, *paths: str) -> str:
    """``git status --porcelain`` of ``paths`` (relative to ``repo``): empty where they are as committed."""
    return output(repo, "status", "--porcelain", "--", *paths)


@dataclass(frozen=True)
class FileStatus:
    """A file's standing in its repository (:func:`file_status`).

    :param root: the repository's work-tree root.
    :param relative: the file's path relative to ``root``.
    :param tracked: whether git tracks the file (in a commit or in the index).
    :param changes: its ``git status --porcelain`` line, empty if it is as last committed.
    :param commit: the last commit that changed it, empty if none has (staged only, or untracked).
    """

    root: str
    relative: str
    tracked: bool
    changes: str
    commit: str

    @property
    def committed(self) -> bool:
        """Committed and unmodified, in the index and the working tree."""
        return self.tracked and not self.changes and bool(self.commit)


def file_status(path: str) -> FileStatus | None:
    """Whether ``path`` is committed and unmodified, and its commit; None if it is not in a git repository."""
    path = os.path.realpath(os.path.abspath(path))
    root = toplevel(os.path.dirname(path))
    if root is None:
        return None
    relative = os.path.relpath(path, root)
    tracked = git(root, "ls-files", "--error-unmatch", "--", relative).returncode == 0
    status = git(root, "status", "--porcelain", "--", relative).stdout.strip()
    commit = git(root, "log", "-1", "--format=%H", "--", relative).stdout.strip() if tracked else ""
    return FileStatus(root, relative, tracked, status, commit)


def show(repo: str, commit: str, path: str) -> str | None:
    """The text of ``path`` (relative to the repository root) as ``commit`` holds it; None where it has no such
    file (or ``repo`` is no repository, or has no such commit)."""
    shown = git(repo, "show", f"{commit}:{path}")
    return shown.stdout if shown.returncode == 0 else None


def archive(repo: str, commit: str, *paths: str) -> bytes:
    """A tar archive of ``paths`` (relative to the repository root) as ``commit`` holds them.

    :raises subprocess.CalledProcessError: no such commit or path.
    """
    # bytes, not text: the one call that does not go through git()
    return _checked(subprocess.run(["git", "-C", repo, "archive", "--format=tar", commit, *paths], capture_output=True)).stdout
