"""Run directories on the host: what a run leaves in one, refusing to mix two runs, clearing one cleanly.

A run directory holds one run: ``run.h5``, ``run.xdmf``, ``checkpoint.h5``,
``summary.json``, ``analysis.json`` and the figures (``RUN_FILES``); a sweep
directory holds ``sweep.json``, ``sweep_stats.json``, ``sweep.png`` and one run directory per member.
``prepare_run_dir`` is called before anything is written: a directory that
already holds a run is refused unless the command resumes it or was told to
replace it (``--force``), in which case the old run's files, and only those,
are removed first, so no summary, figure, xdmf or checkpoint of the old run is
left beside the new one.

One writer per directory: a command that writes into a run or sweep directory holds it
(``writing(path)``) from before it reads or writes anything there until it ends: an exclusive
``flock`` on ``DIR/.jaxdem.lock``, which names the holder (pid, host, command, start). A second
command is refused naming the holder; the kernel releases the lock of a process that was killed,
so a lock file it left behind is taken over. A directory the command created and left empty (it
was refused, or failed before writing) is removed again.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import socket
import sys
import time

RUN_FIGURES = ("profile.png", "compaction.png", "tapped.png", "coordination.png", "bed_height.png", "snapshot.png",
               "clusters.png", "timeseries.png")  # what the post-run report draws (analysis.plots.draw_run_figures)
RUN_FILES = ("run.h5", "run.xdmf", "checkpoint.h5", "checkpoint.h5.tmp", "checkpoint_failure.h5",
             "checkpoint_failure.h5.tmp", "summary.json", "summary.json.tmp", "analysis.json") + RUN_FIGURES + (
             "paraview.png",)
RUN_MARKERS = ("run.h5", "checkpoint.h5")  # a directory with one of these holds a run
SWEEP_PLAN = "sweep_plan.json"  # a sweep's members, base case and overrides, written before its first batch
SWEEP_FILES = ("sweep.json", SWEEP_PLAN, "sweep_stats.json", "sweep.png", "sweep_profiles.png")
SWEEP_MARKERS = ("sweep.json", SWEEP_PLAN)
LOCK_FILE = ".jaxdem.lock"
READ_ONLY = (errno.EROFS, errno.EACCES, errno.EPERM)


class RunDirectoryError(ValueError):
    """An output directory that cannot be used as asked (holds another run, is a file, cannot be made)."""


def _make(path):
    """Create the directory ``path`` if needed; True if this call created it."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise RunDirectoryError(f"--out {path!r} is an existing file, not a directory: give a directory path")
    if os.path.isdir(path):
        return False
    try:
        os.makedirs(path)
    except OSError as exc:
        raise RunDirectoryError(f"--out {path!r} cannot be created: {exc.strerror}"
                                + (" (read-only file system or no permission)" if exc.errno in READ_ONLY else "")) \
            from None
    return True


_HELD = {}  # real path -> [times held by this process, lock file descriptor, created by this hold]


def _holder(lock_path):
    try:
        with open(lock_path) as fh:
            h = json.load(fh)
        return (f"pid {h['pid']} on {h['host']} ({h['command']}, since "
                f"{time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(h['started']))})")
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


def _lock(path):
    """An open descriptor holding the exclusive lock of ``path``; RunDirectoryError if another holds it."""
    lock_path = os.path.join(path, LOCK_FILE)
    while True:
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            if exc.errno in READ_ONLY:
                raise RunDirectoryError(f"--out {path!r} cannot be written: {exc.strerror} (a read-only file system "
                                        "or a directory without write permission): choose another --out") from None
            raise RunDirectoryError(f"--out {path!r} cannot be written: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RunDirectoryError(f"--out {path!r} is in use: {_holder(lock_path)} is writing there; wait for it to "
                                    "end, stop it (Ctrl-C), or choose another --out") from None
        except OSError:
            pass  # a file system without flock: the lock file alone marks the holder
        try:
            same = os.stat(lock_path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:  # not a lock file its holder removed between our open and our flock
            break
        os.close(fd)
    info = {"pid": os.getpid(), "host": socket.gethostname(), "command": " ".join(sys.argv[:6])[:300],
            "started": time.time()}
    os.ftruncate(fd, 0)
    os.write(fd, json.dumps(info).encode())
    return fd


@contextlib.contextmanager
def writing(path, must_exist=False):
    """Hold ``path`` as its one writer for the block (see the module docstring): the directory is made
    if needed (``must_exist``: refused if missing, as a ``--resume`` is), locked, and on exit unlocked;
    if this hold created it and it is empty again, it is removed. Re-entrant within one process."""
    if must_exist and not os.path.isdir(path):
        if os.path.exists(path):
            _make(path)  # the file error
        raise RunDirectoryError(f"--resume: {path!r} does not exist: there is no run to continue there")
    key = os.path.realpath(path) if os.path.isdir(path) else os.path.abspath(path)
    if key in _HELD:
        _HELD[key][0] += 1
        try:
            yield
        finally:
            _HELD[key][0] -= 1
        return
    created = _make(path)
    try:
        fd = _lock(path)
    except BaseException:
        if created:
            _remove_if_empty(path)
        raise
    _HELD[key] = [1, fd, created]
    try:
        yield
    finally:
        del _HELD[key]
        try:
            os.unlink(os.path.join(path, LOCK_FILE))
        except OSError:
            pass
        os.close(fd)
        if created:
            _remove_if_empty(path)


def _remove_if_empty(path):
    try:
        os.rmdir(path)  # only an empty directory goes
    except OSError:
        pass


def holds_run(path) -> list:
    """The run or sweep marker files in ``path`` (empty if it holds none)."""
    if not os.path.isdir(path):
        return []
    return [f for f in RUN_MARKERS + SWEEP_MARKERS if os.path.exists(os.path.join(path, f))]


def clear_run(path, names=RUN_FILES):
    """Remove the files a run writes in ``path`` (nothing else; ``names``: those of them only); return the
    names removed."""
    gone = []
    for name in names:
        f = os.path.join(path, name)
        if os.path.isfile(f):
            os.remove(f)
            gone.append(name)
    return gone


def clear_sweep(path):
    """Remove a sweep's own files and its members' run files (members listed in sweep.json or in its plan)."""
    members = []
    for name, read in (("sweep.json", lambda x: [r["member"] for r in x]),
                       (SWEEP_PLAN, lambda x: [m["member"] for m in x["members"]])):
        index = os.path.join(path, name)
        if os.path.isfile(index):
            try:
                with open(index) as fh:
                    members += [m for m in read(json.load(fh)) if m not in members]
            except (OSError, ValueError, KeyError, TypeError):
                pass
    for m in members:
        d = os.path.join(path, m)
        if os.path.isdir(d) and os.path.dirname(os.path.normpath(d)) == os.path.normpath(path):
            clear_run(d)
            if not os.listdir(d):
                os.rmdir(d)
    for name in SWEEP_FILES:
        f = os.path.join(path, name)
        if os.path.isfile(f):
            os.remove(f)
    clear_run(path)


def _refusal(path, found, what="a run"):
    if "run.h5" in found and "checkpoint.h5" not in found and not any(f in found for f in SWEEP_MARKERS):
        failed = os.path.isfile(os.path.join(path, "checkpoint_failure.h5"))
        return RunDirectoryError(
            f"--out {path!r} already holds a run without a checkpoint to continue from ("
            + ("it failed before its first checkpoint: checkpoint_failure.h5 holds its last good state"
               if failed else "it stopped before its first checkpoint") +
            "): start it again with --force (removes the old files first), or choose another --out")
    return RunDirectoryError(
        f"--out {path!r} already holds {what} ({', '.join(found)}): continue it with --resume, replace it with "
        f"--force (removes the old files first), or choose another --out")


def prepare_run_dir(path, resume=False, force=False):
    """Make ``path`` ready for one run: refuse one that holds another run unless ``resume`` (it is
    continued) or ``force`` (its files are removed first). Errors: ``RunDirectoryError``."""
    if resume and force:
        raise RunDirectoryError("--resume and --force contradict each other: continue the run, or replace it")
    if resume and not os.path.isdir(path):
        if os.path.exists(path):
            _make(path)  # the file error
        raise RunDirectoryError(f"--resume: {path!r} does not exist: there is no run to continue there")
    _make(path)
    found = holds_run(path)
    if resume:
        if "checkpoint.h5" not in found:
            hint = (": the run failed before its first checkpoint (its last good state is in checkpoint_failure.h5); "
                    "start it again with --force" if os.path.isfile(os.path.join(path, "checkpoint_failure.h5"))
                    else "; start a run there without --resume, or with --force if it holds one")
            raise RunDirectoryError(f"--resume: no checkpoint.h5 in {path!r} to continue from{hint}")
        return
    if found and not force:
        raise _refusal(path, found)
    if force:
        clear_sweep(path) if any(f in found for f in SWEEP_MARKERS) else clear_run(path)


def prepare_sweep_dir(path, member_dirs, force=False, resume=False):
    """Make ``path`` ready for a sweep whose members write ``member_dirs``: refuse if it or a member
    directory holds a run, unless ``resume`` (the sweep continues: ``sweep.run_sweep``) or
    ``force`` (then the old sweep's and members' files are removed)."""
    if resume and force:
        raise RunDirectoryError("--resume and --force contradict each other: continue the sweep, or replace it")
    if resume and not os.path.isdir(path):
        raise RunDirectoryError(f"--resume: {path!r} does not exist: there is no sweep to continue there")
    _make(path)
    found = holds_run(path)
    busy = [d for d in member_dirs if holds_run(d)]
    if resume:
        if not found and not busy:
            raise RunDirectoryError(f"--resume: {path!r} holds no sweep to continue")
    elif (found or busy) and not force:
        what = found + [os.path.relpath(d, path) + "/" for d in busy]
        raise _refusal(path, what, "a sweep" if any(f in found for f in SWEEP_MARKERS) else "runs")
    if force:
        clear_sweep(path)
        for d in member_dirs:
            if os.path.isdir(d):
                clear_run(d)
    for d in member_dirs:
        _make(d)
