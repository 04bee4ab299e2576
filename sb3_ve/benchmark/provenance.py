"""
Provenance of benchmark results: the git commit of the code (:func:`git_info`), the machine
(:func:`machine_info`), the package versions (:func:`versions`), the header of every result file of the
``benchmarks/*.py`` scripts (:func:`result_file_header`), and a suite folder's ``meta.json``: every
invocation that filled it (:func:`merge_invocations`) and, per run, the commit and command that made it
(:func:`run_provenance`).
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from sb3_ve.benchmark.store import REPO, RESULTS_DIR


def git_info(path: str | Path | None = None) -> dict[str, Any] | None:
    """
    The git commit of a working tree and whether it had uncommitted changes.

    Changes under :data:`RESULTS_DIR` (new and modified files) do not count: they are the runs a suite is
    adding and its ``meta.json`` (committed after they finish), not changes to the code that produces them.

    :param path: a folder of the working tree (default: the repository of this package)
    :return: ``{"commit", "dirty"}``, or None outside a git working tree
    """
    root = Path(path) if path is not None else REPO
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=all"], cwd=root, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    results = Path(RESULTS_DIR).as_posix() + "/"
    changes = [line for line in status.splitlines() if line and not line[3:].startswith(results)]
    return {"commit": commit, "dirty": bool(changes)}


def result_file_header(**fields: Any) -> dict[str, Any]:
    """
    What every benchmark result file starts with: the command that wrote it, the commit and whether the
    tree was dirty (:func:`git_info`), the torch and Python versions, then ``fields``.

    :param fields: the script's own settings (timing rule, sizes, ...)
    :return: the header, to be written before the file's rows
    """
    git = git_info() or {}
    return {
        "command": command_line(),
        "commit": git.get("commit"),
        "dirty": git.get("dirty"),
        "torch": metadata.version("torch"),
        "python": platform.python_version(),
        **fields,
    }


def versions() -> dict[str, Any]:
    """Python, platform, the relevant package versions and the git commit of the package's working tree."""
    packages = [
        "sb3-ve",
        "stable-baselines3",
        "sb3-contrib",
        "rl_zoo3",
        "torch",
        "gymnasium",
        "gymnasium-robotics",
        "mujoco",
        "nflows",
        "numpy",
        "matplotlib",
        "ray",
    ]
    found: dict[str, str | None] = {}
    for package in packages:
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = None
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "packages": found,
        "git": git_info(),
    }


def machine_info() -> dict[str, Any]:
    """
    The machine a run trained on, for reading its seconds: wall-clock times compare only between runs of one
    kind of machine and load (a later sitting may get another VM).

    :return: ``cpu`` (the CPU model, from ``/proc/cpuinfo`` where there is one), ``cpus`` (logical CPUs),
        ``platform`` and ``load_average`` (1, 5 and 15 minutes, taken when the run ends: the 15-minute value
        tells how many processes shared the machine; None where the OS has none)
    """
    cpu = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    try:
        load: list[float] | None = [round(value, 2) for value in os.getloadavg()]
    except OSError:
        load = None
    return {"cpu": cpu, "cpus": os.cpu_count(), "platform": platform.platform(), "load_average": load}


def now() -> str:
    """The local time as ``meta.json`` and ``result.json`` record it: ``2026-01-31T12:00:00+0000``."""
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def command_line() -> str:
    """The command line of this process, as a shell would take it (``python -m sb3_ve.benchmark ...``)."""
    return shlex.join(getattr(sys, "orig_argv", sys.argv))


def read_meta(suite_dir: Path) -> dict[str, Any]:
    """
    A suite folder's ``meta.json``.

    :param suite_dir: the suite folder
    :return: its contents, or an empty dict where it has none
    """
    path = suite_dir / "meta.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def merge_invocations(ours: Sequence[Mapping[str, Any]], on_disk: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """
    The invocations of a suite folder after this one: ours (read when it started, plus its own) and those
    that other invocations, run side by side, wrote to ``meta.json`` meanwhile; ordered by start time.

    :param ours: this invocation's list (its own entry last)
    :param on_disk: the list in ``meta.json`` now
    :return: every invocation once (identified by command and start time): ours wins, but never with a copy that
        lacks the ``"finished"`` of the other (another invocation side by side, which started before ours and
        finished meanwhile, is in ours only as it was when ours started)
    """
    merged: dict[tuple[Any, Any], dict[str, Any]] = {}
    for entry in (*on_disk, *ours):
        key = (entry.get("command"), entry.get("started"))
        if key not in merged or "finished" in entry or "finished" not in merged[key]:
            merged[key] = dict(entry)
    return sorted(merged.values(), key=lambda entry: str(entry.get("started", "")))


def write_meta(suite_dir: Path, meta: Mapping[str, Any]) -> None:
    """
    Write a suite folder's ``meta.json``.

    :param suite_dir: the suite folder
    :param meta: its contents (values JSON cannot hold are written as text)
    """
    (suite_dir / "meta.json").write_text(json.dumps(meta, indent=2, default=str))


def run_provenance(results: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """
    ``meta.json``'s run list: per run the commit, whether the tree was dirty, the benchmark command, when it
    finished and the CPU it ran on.

    :param results: the finished runs (:func:`~sb3_ve.benchmark.store.read_results`)
    :return: run key -> its provenance, by run key
    """
    return {
        result["run_key"]: {
            "commit": (result.get("git") or {}).get("commit"),
            "dirty": (result.get("git") or {}).get("dirty"),
            "command": result.get("benchmark_command"),
            "finished": result.get("finished"),
            "cpu": (result.get("machine") or {}).get("cpu"),
        }
        for result in sorted(results, key=lambda r: r["run_key"])
    }
