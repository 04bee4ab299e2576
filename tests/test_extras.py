"""
Without the zoo extra (README command 1: ``pip install -e .``), every RL Zoo / plotting entry point fails with a
message that names the missing module and ``pip install "sb3-ve[zoo]"``, not a bare ``ModuleNotFoundError``.

The modules are hidden in a subprocess (``sys.modules[name] = None`` makes ``import name`` fail as if it were
not installed), so these tests run with or without the extras installed. (matplotlib comes with the core
install: nflows imports it.)
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from sb3_ve.utils import EXTRA_MODULES, extra_install_hint

HINT = 'pip install "sb3-ve[zoo]"'


def _run_hidden(module: str, hidden: str, *args: str) -> subprocess.CompletedProcess:
    """``python -m module args`` with ``hidden`` not importable."""
    code = (
        "import runpy, sys\n"
        f"sys.modules[{hidden!r}] = None\n"
        f"sys.argv = [{module!r}, *{list(args)!r}]\n"
        f"runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    ("module", "hidden"),
    [
        ("sb3_ve.plot", "yaml"),  # python -m sb3_ve.plot after pip install -e .
        ("sb3_ve.train", "rl_zoo3"),
        ("sb3_ve.train", "yaml"),  # rl_zoo3 needs it: named, not "rl_zoo3 is missing"
        ("sb3_ve.enjoy", "rl_zoo3"),
        ("sb3_ve.enjoy", "requests"),  # rl_zoo3.enjoy imports it without declaring it
    ],
)
def test_entry_point_names_the_missing_module_and_the_fix(module, hidden):
    args = ("curves", ".") if module == "sb3_ve.plot" else ("--help",)
    process = _run_hidden(module, hidden, *args)
    assert process.returncode != 0
    last_line = process.stderr.strip().splitlines()[-1]
    assert last_line.startswith("ModuleNotFoundError: ") and module in last_line, process.stderr[-2000:]
    assert f"module {hidden!r}" in last_line and HINT in last_line, last_line


def test_hint_passes_other_import_errors_unchanged():
    """A module that no extra installs keeps its own error (no misleading install hint)."""
    with pytest.raises(ModuleNotFoundError) as caught, extra_install_hint("tool"):
        import sb3_ve_no_such_module  # noqa: F401
    assert caught.value.name == "sb3_ve_no_such_module" and "sb3-ve[" not in str(caught.value)
    with pytest.raises(ImportError, match="cannot import name") as caught, extra_install_hint("tool"):
        from sb3_ve import no_such_name  # noqa: F401
    assert "sb3-ve[" not in str(caught.value)


def test_hint_finds_the_module_behind_a_wrapped_import_error():
    """An ImportError raised from a ModuleNotFoundError (as sb3_ve.zoo raises one) is traced to the missing module."""
    with pytest.raises(ModuleNotFoundError, match=r"tool needs the Python module 'optuna'.*sb3-ve\[zoo\]") as caught:
        with extra_install_hint("tool"):
            try:
                raise ModuleNotFoundError("No module named 'optuna.samplers'", name="optuna.samplers")
            except ImportError as error:
                raise ImportError("RL Zoo is missing something") from error
    assert caught.value.name == "optuna.samplers"
    assert set(EXTRA_MODULES["zoo"]) >= {"rl_zoo3", "yaml", "matplotlib", "requests"}
    with pytest.raises(ValueError, match="Unknown extra"), extra_install_hint("tool", extra="nope"):
        pass


def test_every_install_hint_names_its_extra(monkeypatch, tmp_path):
    """The benchmark's Ray backend and its up-front check give the same hint, naming the extra that installs the module."""
    pytest.importorskip("rl_zoo3")
    from sb3_ve.benchmark.execution import _run_ray
    from sb3_ve.utils import check_extra_modules

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(
        ModuleNotFoundError, match=r"needs the Python module 'ray' \(package ray\).*pip install \"sb3-ve\[ray\]\""
    ):
        _run_ray([], tmp_path, 1, (), None, {})
    monkeypatch.setitem(sys.modules, "yaml", None)
    with pytest.raises(ModuleNotFoundError, match=r"tool needs the Python module 'yaml' \(package pyyaml\)") as caught:
        check_extra_modules("tool", ("matplotlib", "yaml"))
    assert HINT in str(caught.value) and caught.value.name == "yaml"
    check_extra_modules("tool", ("matplotlib",))  # installed: nothing happens
