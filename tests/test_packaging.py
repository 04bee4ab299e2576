"""
Packaging: what a user installs is what the repository holds.

* ``python -m build`` makes an sdist and, from the sdist, a wheel (as it does by default), from a copy
  of the working tree (the files git tracks or would track), so that nothing is written into the
  checkout and a file left out of the sdist breaks the wheel build;
* the wheel holds every module and every data file under ``sb3_ve/`` (the patterns of
  ``[options.package_data]`` in setup.cfg, e.g. the YAML hyperparameter files, and ``py.typed``);
* the version in the file names and in the wheel's METADATA is ``sb3_ve.__version__``, and the
  console scripts of setup.cfg are in the wheel and installed with it;
* the wheel installs into a fresh virtual environment (``--no-deps``; the dependencies come from the
  site-packages of the interpreter that runs the tests, a user's venv or the base interpreter) and
  imports from outside the repository, from the new environment (not from an editable checkout), with
  its package data readable through ``importlib.resources``;
* the docs' quickstart (``docs/examples/quickstart.py``) runs, with a tiny budget.
"""

from __future__ import annotations

import configparser
import fnmatch
import os
import shutil
import site
import subprocess
import sys
import tarfile
import zipfile
from email.parser import Parser
from pathlib import Path

import pytest

import sb3_ve

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "sb3_ve"
# never copied into the build tree (build outputs, caches, virtual environments)
IGNORED = {".git", ".tox", "build", "dist", "__pycache__", ".mypy_cache", ".ruff_cache", ".pytest_cache", "_build"}


def _run(args: list[str], cwd: Path, timeout: float = 300, env: dict[str, str] | None = None) -> str:
    result = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert result.returncode == 0, f"{' '.join(args)} failed ({result.returncode}):\n{result.stdout}\n{result.stderr}"
    return result.stdout


def _source_files() -> list[str]:
    """Files of the working tree that git tracks or would track (respects .gitignore), relative to ROOT."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
            cwd=ROOT,
            capture_output=True,
            check=True,
            timeout=60,
        ).stdout.decode()
        files = [name for name in listed.split("\0") if name]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (e.g. an unpacked sdist)
        files = [path.relative_to(ROOT).as_posix() for path in ROOT.rglob("*") if path.is_file()]
    return sorted(
        name
        for name in files
        if (ROOT / name).is_file()
        and not IGNORED.intersection(Path(name).parts)
        and not any(part.endswith(".egg-info") for part in Path(name).parts)
    )


def _package_data_patterns() -> list[str]:
    """``[options.package_data]`` patterns (``sb3_ve = py.typed``, ``sb3_ve.hyperparams = *.yml``, ...) as paths."""
    config = configparser.ConfigParser()
    config.read(ROOT / "setup.cfg")
    patterns = []
    for package, raw in config.items("options.package_data") if config.has_section("options.package_data") else []:
        folder = package.replace(".", "/") if package else PACKAGE
        patterns += [f"{folder}/{pattern.strip()}" for pattern in raw.replace("\n", ",").split(",") if pattern.strip()]
    return patterns


def _console_scripts() -> dict[str, str]:
    """``[options.entry_points] console_scripts`` of setup.cfg: name -> ``module:function``."""
    config = configparser.ConfigParser()
    config.read(ROOT / "setup.cfg")
    raw = config.get("options.entry_points", "console_scripts", fallback="")
    scripts = {}
    for line in raw.splitlines():
        if "=" in line:
            name, target = (part.strip() for part in line.split("=", 1))
            scripts[name] = target
    return scripts


def _parent_site_dirs() -> list[str]:
    """Site-packages folders of the interpreter running the tests (a user's venv, or the base interpreter), in order."""
    dirs = list(site.getsitepackages())
    if site.ENABLE_USER_SITE:
        dirs.append(site.getusersitepackages())
    return [folder for folder in dict.fromkeys(dirs) if Path(folder).is_dir()]


def _venv_seeing_this_interpreter(venv: Path) -> Path:
    """
    A fresh venv whose ``sys.path`` continues with this interpreter's site-packages (after its own).

    ``python -m venv --system-site-packages`` would see the *base* interpreter's site-packages, which
    inside a user's venv lack the dependencies. A ``.pth`` file in the new venv's site-packages instead
    calls ``site.addsitedir`` on each folder of :func:`_parent_site_dirs`: the folders come after the
    new venv's own site-packages (what is installed there wins, e.g. over an editable install of the
    checkout), and their ``.pth`` files are processed as ``--system-site-packages`` would.

    :param venv: folder of the new venv
    :return: its python executable
    """
    _run([sys.executable, "-m", "venv", str(venv)], cwd=venv.parent)
    python = venv / ("Scripts" if os.name == "nt" else "bin") / "python"
    own_site = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=venv.parent)
    lines = [f"import site; site.addsitedir({folder!r})" for folder in _parent_site_dirs()]
    Path(own_site.strip(), "zz_parent_site_packages.pth").write_text("\n".join(lines) + "\n")
    return python


def test_package_data_rule_covers_every_data_file():
    """Every non-Python file under sb3_ve/ (YAML hyperparameters, py.typed, ...) matches a package_data pattern."""
    patterns = _package_data_patterns()
    assert f"{PACKAGE}/py.typed" in patterns
    assert any(pattern.endswith(".yml") for pattern in patterns), "the YAML hyperparameter files must be package data"
    data_files = [name for name in _source_files() if name.startswith(f"{PACKAGE}/") and not name.endswith(".py")]
    uncovered = [name for name in data_files if not any(fnmatch.fnmatch(name, pattern) for pattern in patterns)]
    assert not uncovered, f"files under {PACKAGE}/ that no [options.package_data] pattern of setup.cfg ships: {uncovered}"


def test_sdist_and_wheel_build_and_the_wheel_installs(tmp_path):
    pytest.importorskip("build", reason="the tests extra installs build (pip install -e '.[tests]')")
    project = tmp_path / "project"
    files = _source_files()
    for name in files:
        (project / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, project / name)
    dist = tmp_path / "dist"
    # no isolation: setuptools comes from this environment (the tests extra), no download
    _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(dist), str(project)], cwd=tmp_path)
    version = sb3_ve.__version__
    sdists, wheels = sorted(dist.glob("*.tar.gz")), sorted(dist.glob("*.whl"))
    assert [p.name for p in sdists] == [f"sb3_ve-{version}.tar.gz"], sdists
    assert [p.name for p in wheels] == [f"sb3_ve-{version}-py3-none-any.whl"], wheels

    package_files = [name for name in files if name.startswith(f"{PACKAGE}/")]
    expected = {
        name
        for name in package_files
        if name.endswith(".py") or any(fnmatch.fnmatch(name, pattern) for pattern in _package_data_patterns())
    }
    assert f"{PACKAGE}/py.typed" in expected

    with zipfile.ZipFile(wheels[0]) as wheel:
        names = set(wheel.namelist())
        missing = sorted(expected - names)
        assert not missing, f"the wheel lacks {missing}"
        metadata = Parser().parsestr(wheel.read(f"sb3_ve-{version}.dist-info/METADATA").decode())
        entry_points = configparser.ConfigParser()
        if _console_scripts():
            entry_points.read_string(wheel.read(f"sb3_ve-{version}.dist-info/entry_points.txt").decode())
    assert metadata["Name"] == "sb3-ve"
    assert metadata["Version"] == version, f"METADATA version {metadata['Version']} != sb3_ve.__version__ {version}"
    assert any(req.startswith("stable-baselines3") for req in metadata.get_all("Requires-Dist")), "install_requires lost"
    for name, target in _console_scripts().items():
        assert entry_points.get("console_scripts", name, fallback=None) == target, f"console script {name} missing"

    with tarfile.open(sdists[0]) as sdist:
        prefix = f"sb3_ve-{version}/"
        in_sdist = {member.name[len(prefix) :] for member in sdist.getmembers() if member.isfile()}
    wanted = expected | {"README.md", "CHANGELOG.md", "setup.cfg", "pyproject.toml", "MANIFEST.in", "tox.ini", "docs/conf.py"}
    missing = sorted(name for name in wanted if (project / name).exists() and name not in in_sdist)
    assert not missing, f"the sdist lacks {missing}"

    # a fresh venv that sees this interpreter's dependencies, the wheel installed into it without them
    venv = tmp_path / "venv"
    python = _venv_seeing_this_interpreter(venv)
    _run(
        [str(python), "-m", "pip", "install", "--no-deps", "--ignore-installed", "--no-index", "-q", str(wheels[0])],
        cwd=tmp_path,
    )
    for name in _console_scripts():
        assert (python.parent / name).is_file() or (python.parent / f"{name}.exe").is_file(), f"{name} not installed"
    env = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "PYTHONHOME")}
    out = _run(
        [
            str(python),
            "-c",
            "import importlib.metadata, importlib.resources, sb3_ve;"
            "print(sb3_ve.__version__);"
            "print(importlib.metadata.version('sb3-ve'));"
            "print(sb3_ve.__file__);"
            "root = importlib.resources.files('sb3_ve');"
            "print((root / 'py.typed').is_file());"
            "hp = root / 'hyperparams';"
            "print(sorted(p.name for p in hp.iterdir() if p.name.endswith(('.yml', '.yaml'))) if hp.is_dir() else [])",
        ],
        cwd=tmp_path,  # outside the repository: nothing is imported from the checkout
        env=env,
    )
    printed_version, dist_version, module_file, typed, hyperparams = out.strip().splitlines()[-5:]
    assert printed_version == version and dist_version == version
    assert Path(module_file).resolve().is_relative_to(venv.resolve()), f"sb3_ve was imported from {module_file}"
    assert typed == "True"
    shipped_yaml = sorted(
        Path(name).name for name in expected if name.startswith(f"{PACKAGE}/hyperparams/") and name.endswith((".yml", ".yaml"))
    )
    assert hyperparams == str(shipped_yaml)


def test_docs_quickstart_runs(tmp_path):
    """The 20-line example of docs/guide/quickstart.rst trains, evaluates and saves (1100 steps, 1 episode)."""
    source = (ROOT / "docs" / "examples" / "quickstart.py").read_text()
    budgets = {"total_timesteps=20_000": "total_timesteps=1_100", "n_episodes=20": "n_episodes=1"}
    for full, tiny in budgets.items():
        assert full in source, f"docs/examples/quickstart.py no longer contains {full!r}: update this test"
        source = source.replace(full, tiny)
    script = tmp_path / "quickstart.py"
    script.write_text(source)
    out = _run([sys.executable, str(script)], cwd=tmp_path, timeout=600)
    assert "success rate:" in out
    assert (tmp_path / "vesac_pointmaze.zip").is_file()
