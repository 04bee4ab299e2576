"""
Run-time checks of the set-up: torch threads, and the install hint of a missing extra.

:func:`extra_install_hint` turns the ``ModuleNotFoundError`` of a module that one of sb3-ve's extras
installs (``yaml`` of the ``zoo`` extra for ``python -m sb3_ve.plot``, ``ray`` of the ``ray`` extra for
``--backend ray``, ...) into one that names the module, the tool that needs it and the
``pip install "sb3-ve[<extra>]"`` command; :func:`check_extra_modules` raises the same error before anything
is imported. They are sb3-ve's only install hints.

:func:`warn_if_slow_torch_threads` (called by :class:`~sb3_ve.VESAC` when it builds its networks) warns
once per process when torch trains on the CPU with several intra-op threads on a machine with few
cores. SB3's networks are small (two layers of 256 units, batches of a few hundred rows), too small
for torch's threads to pay off; with few cores the threads compete with the environment, the
replay-buffer sampling and any other process for the same cores, and every operation waits for the
slowest thread. On a 2-core machine 30 VESAC updates on pixels took 95.8 s with torch's default of
2 threads and 7.2 s with ``torch.set_num_threads(1)``.

The rule (:func:`slow_torch_threads`): the device is a CPU, ``torch.get_num_threads() > 1``, and the
process may use at most :data:`FEW_CORES` cores, or fewer cores than torch has threads. The fix is
``torch.set_num_threads(1)`` before training (``python -m sb3_ve.train`` and ``sb3_ve.enjoy`` pass
``--num-threads 1``). Silence the warning with the standard warnings filter::

    import warnings
    from sb3_ve.utils import TorchThreadsWarning

    warnings.filterwarnings("ignore", category=TorchThreadsWarning)
"""

from __future__ import annotations

import importlib.util
import os
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import torch as th

#: machines whose process may use at most this many CPU cores get the warning (see :func:`slow_torch_threads`)
FEW_CORES = 4

_warned = False


class TorchThreadsWarning(UserWarning):
    """
    torch trains on the CPU with several threads on a machine where that is slow (see :mod:`sb3_ve.utils`).

    :param kwargs: none (as for any ``UserWarning``: the message is the positional argument)
    """


def available_cpu_cores() -> int:
    """
    CPU cores this process may use.

    :return: the size of its CPU affinity set (``os.cpu_count()`` where the platform has none), capped
        by a cgroup v2 CPU quota (``/sys/fs/cgroup/cpu.max``, e.g. a container limited to 2 CPUs) when one is set
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        cores = os.cpu_count() or 1
    try:
        with open("/sys/fs/cgroup/cpu.max") as file:
            quota, period = file.read().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, int(int(quota) // int(period))))
    except (OSError, ValueError):
        pass
    return max(1, cores)


def slow_torch_threads(device: th.device | str, few_cores: int = FEW_CORES) -> bool:
    """
    Whether torch runs with more intra-op threads than is fast on this machine.

    :param device: the device the networks are on (only ``cpu`` can be slow this way)
    :param few_cores: a process that may use at most this many cores is a small machine
    :return: True iff ``device`` is a CPU, ``torch.get_num_threads() > 1``, and the process may use at
        most ``few_cores`` cores or fewer cores than torch has threads (:func:`available_cpu_cores`)
    """
    if th.device(device).type != "cpu":
        return False
    threads = th.get_num_threads()
    if threads <= 1:
        return False
    cores = available_cpu_cores()
    return cores <= few_cores or cores < threads


def warn_if_slow_torch_threads(device: th.device | str, few_cores: int = FEW_CORES) -> bool:
    """
    Warn (once per process, :class:`TorchThreadsWarning`) when :func:`slow_torch_threads` holds, naming the fix.

    :param device: the device the networks are on
    :param few_cores: see :func:`slow_torch_threads`
    :return: whether this call warned (the warnings filters may still hide it)
    """
    global _warned
    if _warned or not slow_torch_threads(device, few_cores):
        return False
    _warned = True
    warnings.warn(
        f"torch trains on the CPU with {th.get_num_threads()} threads, and this process may use "
        f"{available_cpu_cores()} CPU cores: with few cores, torch's threads slow SB3's small networks down "
        "several times (e.g. 13x on 2 cores). Call torch.set_num_threads(1) before training "
        "(python -m sb3_ve.train does, --num-threads 1). Silence this with "
        "warnings.filterwarnings('ignore', category=sb3_ve.utils.TorchThreadsWarning).",
        TorchThreadsWarning,
        stacklevel=2,
    )
    return True


#: top-level modules that each extra of setup.cfg installs (directly or as a dependency of rl_zoo3),
#: with their pip names
EXTRA_MODULES: dict[str, dict[str, str]] = {
    "zoo": {
        "rl_zoo3": "rl_zoo3",
        "yaml": "pyyaml",
        "matplotlib": "matplotlib",
        "requests": "requests",
        "optuna": "optuna",
        "huggingface_sb3": "huggingface_sb3",
        "huggingface_hub": "huggingface_hub",
    },
    "ray": {"ray": "ray"},
}


def _missing_module(error: BaseException | None) -> str | None:
    """Name of the module of the first ``ModuleNotFoundError`` in an error's cause chain (None if there is none)."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, ModuleNotFoundError) and error.name:
            return error.name
        error = error.__cause__ or error.__context__
    return None


@contextmanager
def extra_install_hint(tool: str, extra: str = "zoo") -> Iterator[None]:
    """
    Within the block, an import that fails for want of a module of an extra raises a ``ModuleNotFoundError``
    that names the module, ``tool`` and the fix ``pip install "sb3-ve[<extra>]"``.

    Other import errors (a module that no extra installs) pass unchanged.

    :param tool: what needs the module, e.g. ``"python -m sb3_ve.plot"``
    :param extra: the extra of setup.cfg that installs it (a key of :data:`EXTRA_MODULES`)
    """
    if extra not in EXTRA_MODULES:
        raise ValueError(f"Unknown extra {extra!r}; sb3-ve's extras with tool modules are {sorted(EXTRA_MODULES)}.")
    try:
        yield
    except ImportError as error:
        missing = _missing_module(error)
        top = missing.split(".")[0] if missing else None
        if missing is None or top not in EXTRA_MODULES[extra]:
            raise
        raise ModuleNotFoundError(
            f"{tool} needs the Python module {top!r} (package {EXTRA_MODULES[extra][top]}), which sb3-ve's "
            f'{extra!r} extra installs: pip install "sb3-ve[{extra}]" (in a checkout of the repository: '
            f'pip install -e ".[{extra}]").',
            name=missing,
        ) from error


def check_extra_modules(tool: str, modules: Sequence[str], extra: str = "zoo") -> None:
    """
    Fail early, with :func:`extra_install_hint`'s message, when one of ``modules`` cannot be imported; the modules
    are looked up, not imported (a quick check before a command line parses its arguments).

    :param tool: what needs the modules, e.g. ``"python -m sb3_ve.benchmark"``
    :param modules: top-level modules of ``extra`` (keys of :data:`EXTRA_MODULES`)
    :param extra: the extra of setup.cfg that installs them
    :raises ModuleNotFoundError: naming the first missing module, ``tool`` and ``pip install "sb3-ve[<extra>]"``
    """
    with extra_install_hint(tool, extra):
        for module in modules:
            try:
                found = importlib.util.find_spec(module) is not None
            except (ImportError, ValueError):  # ValueError: a module set to None in sys.modules
                found = False
            if not found:
                raise ModuleNotFoundError(f"No module named {module!r}", name=module)
