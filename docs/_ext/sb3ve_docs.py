"""
Local Sphinx extension of the sb3-ve docs.

* ``{source}`` role (``:source:`` in reST): ``{source}`sb3_ve.vesac.planner.SubgoalPlanner.loss``` renders
  a cross-reference to the object and the file and line range that implement it, computed from the
  code at build time, so the "Method" page never cites stale line numbers. ``object@marker``
  narrows the range to the block of ``object`` that starts at the line containing ``marker`` and
  ends before the next ``# ---`` comment or the first line indented less than the marker (the
  numbered steps of ``VESAC.train``). An object that no longer exists, or a marker that is not
  found, is a warning (an error under ``-W``).
* ``benchmark-results`` directive: one table per ``benchmarks/results/*.json``, the learning results
  of the committed suites (``benchmarks/results/<suite>/aggregate.json``: final evaluation, time to
  solve and its VE / SAC + HER ratios), the archived suite versions
  (``benchmarks/results/archive/<suite>-v<version>/``, labelled as such) and every PNG under
  ``benchmarks/``, read when the docs are built, so the results page shows what is committed (in a
  git checkout: only files tracked by git, never a local experiment).
* A completeness check of the public API: every name exported by ``sb3_ve``, ``sb3_ve.envs``,
  ``sb3_ve.vesac`` and ``sb3_ve.gcsl``, and every public class of any module of the package, must be in the API
  reference, and every parameter of such a class or function must have a ``:param:`` entry (in the
  class or, for a parameter passed on to a base class such as SB3's ``SACPolicy``, in that base).
  Gaps are warnings (errors under ``-W``).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import json
import pkgutil
import subprocess
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.parsers.rst import directives
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util import logging
from sphinx.util.docutils import SphinxDirective

from sb3_ve.benchmark.report import (
    TIME_NOTE,
    at_steps_note,
    at_steps_rows,
    final_note,
    final_rows,
    heading,
    load_aggregate,
    time_rows,
)

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
PACKAGE = "sb3_ve"
PUBLIC_MODULES = ("sb3_ve", "sb3_ve.vesac", "sb3_ve.gcsl", "sb3_ve.envs")
STEP_END = "# ---"


# ---------------------------------------------------------------------------------------------- {source}
def resolve_object(path: str) -> tuple[str, Any]:
    """Import ``package.module.Class.attribute``: the longest importable module prefix, then attributes."""
    parts = path.split(".")
    for split in range(len(parts), 0, -1):
        try:
            obj: Any = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        for name in parts[split:]:
            obj = inspect.getattr_static(obj, name) if inspect.isclass(obj) else getattr(obj, name)
        return ".".join(parts[:split]), obj
    raise ImportError(f"no importable module in {path!r}")


def source_lines(path: str, marker: str | None = None) -> tuple[str, int, int]:
    """Repository-relative file and first/last line (1-based, inclusive) of an object, or of one marked block in it."""
    _, obj = resolve_object(path)
    if isinstance(obj, (staticmethod, classmethod)):
        obj = obj.__func__
    if isinstance(obj, property):
        obj = obj.fget
    obj = inspect.unwrap(obj)
    lines, first = inspect.getsourcelines(obj)
    file = Path(inspect.getsourcefile(obj) or "")
    package_root = Path(importlib.import_module(path.split(".")[0]).__file__ or "").resolve().parents[1]
    try:
        shown = file.resolve().relative_to(package_root).as_posix()
    except ValueError:
        shown = file.name
    last = first + len(lines) - 1
    if marker is not None:
        starts = [i for i, line in enumerate(lines) if marker in line]
        if not starts:
            raise ValueError(f"marker {marker!r} not found in the source of {path}")
        start = starts[0]
        indent = len(lines[start]) - len(lines[start].lstrip())

        def ends_block(line: str) -> bool:
            stripped = line.strip()
            return stripped.startswith(STEP_END) or (bool(stripped) and len(line) - len(line.lstrip()) < indent)

        end = next((i for i in range(start + 1, len(lines)) if ends_block(lines[i])), len(lines))
        while end > start + 1 and not lines[end - 1].strip():
            end -= 1
        first, last = first + start, first + end - 1
    return shown, first, last


def source_role(name: str, rawtext: str, text: str, lineno: int, inliner: Any, options: Any = None, content: Any = None):
    """``{source}`dotted.path[@marker]``` -> cross-reference + ``(file, lines a-b)``."""
    target, _, marker = text.partition("@")
    target = target.strip()
    try:
        shown, first, last = source_lines(target, marker.strip() or None)
    except Exception as error:  # any failure is a docs bug: report it where it is
        message = inliner.reporter.warning(f"{{source}} {text!r}: cannot resolve it ({error!r})", line=lineno)
        return [inliner.problematic(rawtext, rawtext, message)], [message]
    env = inliner.document.settings.env
    module_name, _ = resolve_object(target)
    title = target[len(module_name) + 1 :] or target  # "SubgoalPlanner.loss" for sb3_ve.vesac.planner.SubgoalPlanner.loss
    xref_role = env.get_domain("py").role("obj")
    xref_nodes, messages = xref_role("py:obj", rawtext, f"{title} <{target}>", lineno, inliner, {}, [])
    span = f"line {first}" if first == last else f"lines {first}\N{EN DASH}{last}"
    return [*xref_nodes, nodes.Text(" ("), nodes.literal(shown, shown), nodes.Text(f", {span})")], messages


# ---------------------------------------------------------------------------------------------- results
def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
    if isinstance(value, dict):
        return ", ".join(f"{key} {_cell(item)}" for key, item in value.items())
    if isinstance(value, list):
        return ", ".join(_cell(item) for item in value)
    return str(value)


def json_table_rst(path: Path) -> list[str]:
    """reST for one result file: its scalar fields as a line, its list of row dicts as a list-table."""
    data = json.loads(path.read_text())
    rel = path.relative_to(REPO).as_posix()
    out = [f".. rubric:: ``{rel}``", ""]
    rows: Any = data
    scalars: dict[str, Any] = {}
    if isinstance(data, dict):
        tables = [key for key, value in data.items() if isinstance(value, list) and value and isinstance(value[0], dict)]
        rows = data[tables[0]] if tables else None
        for key, value in data.items():
            if isinstance(value, dict):  # e.g. {"meta": {...}}: its scalars describe the run
                scalars.update({k: v for k, v in value.items() if not isinstance(v, (list, dict))})
            elif not isinstance(value, list):
                scalars[key] = value
    if scalars:
        out += ["Run: " + ", ".join(f"{key} ``{value}``" for key, value in scalars.items()) + ".", ""]
    if not (isinstance(rows, list) and rows and all(isinstance(row, dict) for row in rows)):
        out += [".. code-block:: json", ""] + ["   " + line for line in json.dumps(data, indent=2).splitlines()] + [""]
        return out
    columns: list[str] = []
    for row in rows:
        columns += [key for key in row if key not in columns]
    out += [".. list-table::", "   :header-rows: 1", ""]
    out += ["   * - " + "\n     - ".join(f"``{column}``" for column in columns)]
    for row in rows:
        out += ["   * - " + "\n     - ".join(_cell(row.get(column, "")) or " " for column in columns)]
    return [*out, ""]


def _list_table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = [".. list-table::", "   :header-rows: 1", ""]
    out += ["   * - " + "\n     - ".join(f"``{column}``" for column in header)]
    for row in rows:
        out += ["   * - " + "\n     - ".join(cell.replace("*", "\\*") or " " for cell in row)]
    return [*out, ""]


def _commits(meta: dict[str, Any]) -> list[str]:
    """The commits that produced the runs (``meta.json``'s ``runs``), else the last invocation's."""
    commits = sorted({str(run["commit"])[:10] for run in meta.get("runs", {}).values() if run.get("commit")})
    if commits:
        return commits
    commit = (meta.get("versions", {}).get("git") or {}).get("commit")
    return [str(commit)[:10]] if commit else []


def aggregate_rst(path: Path) -> list[str]:
    """
    reST for one ``aggregate.json`` of ``python -m sb3_ve.benchmark``: the final evaluation (a row per env
    and metric, a column per method, cells ``mean [low, high]``), the time to solve with its ratios
    where the runs were committed, the evaluations at the suite's ``report_steps``, and the command and
    commits of the suite's ``meta.json``.
    """
    summary = load_aggregate(path)
    rel = path.relative_to(REPO).as_posix()
    out = [f".. rubric:: Suite ``{heading(summary)}`` (``{rel}``)", ""]
    meta_path = path.parent / "meta.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        commits = _commits(meta)
        runs = len(meta.get("runs", {}))
        out += [
            f"Command: ``{meta.get('command', '?')}``"
            + (f"; {runs} runs" if runs else "")
            + (f", commit(s) {', '.join(f'``{c}``' for c in commits)}" if commits else "")
            + ".",
            "",
        ]
    out += [final_note(summary) + " " + summary.get("ci", ""), ""]
    out += _list_table(*final_rows(summary))
    header, rows = time_rows(summary)
    if rows:
        out += [TIME_NOTE, ""]
        out += _list_table(header, rows)
    header, rows = at_steps_rows(summary)
    if rows:
        out += [at_steps_note(summary), ""]
        out += _list_table(header, rows)
    return out


def committed(paths: list[Path]) -> list[Path]:
    """The paths git tracks (all of them outside a git checkout, e.g. an sdist)."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "--", *[str(p.relative_to(REPO)) for p in paths]],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        return paths
    tracked = set(listed)
    return [p for p in paths if p.relative_to(REPO).as_posix() in tracked]


class BenchmarkResults(SphinxDirective):
    """
    Tables of ``benchmarks/results/*.json`` (``:tables:``), of the committed ``benchmarks/results/<suite>/aggregate.json``
    files of ``python -m sb3_ve.benchmark`` (``:aggregates:``) and of the archived suite versions
    (``:archived:``), or the PNG plots under ``benchmarks/`` (``:plots:``).

    The directive writes reST, so it belongs on a reST page (in a MyST page its content would be read as Markdown).
    """

    option_spec = {  # noqa: RUF012
        "tables": directives.flag,
        "aggregates": directives.flag,
        "archived": directives.flag,
        "plots": directives.flag,
    }

    def run(self) -> list[nodes.Node]:
        lines: list[str] = []
        if "tables" in self.options:
            files = sorted((REPO / "benchmarks" / "results").glob("*.json"))
            for path in files:
                self.env.note_dependency(str(path))
                lines += json_table_rst(path)
            if not files:
                lines += ["*No result file is committed under* ``benchmarks/results/`` *yet.*", ""]
        results = REPO / "benchmarks" / "results"
        if "aggregates" in self.options:
            files = committed(sorted(p for p in results.glob("*/aggregate.json") if p.parent.name != "archive"))
            for path in files:
                self.env.note_dependency(str(path))
                lines += aggregate_rst(path)
            if not files:
                lines += [
                    "*No result of the current suite versions* (``benchmarks/results/<suite>/aggregate.json`` *of*"
                    " ``python -m sb3_ve.benchmark --save-results``) *is committed yet.*",
                    "",
                ]
        if "archived" in self.options:
            files = committed(sorted(results.glob("archive/*/aggregate.json")))
            for path in files:
                self.env.note_dependency(str(path))
                lines += aggregate_rst(path)
            if not files:
                lines += ["*No archived suite version is committed.*", ""]
        if "plots" in self.options:
            plots = committed(sorted((REPO / "benchmarks").rglob("*.png")))
            for path in plots:
                rel = path.relative_to(REPO).as_posix()
                self.env.note_dependency(str(path))
                lines += [f".. figure:: /../{rel}", "   :width: 100%", "", f"   ``{rel}``", ""]
            if not plots:
                lines += ["*No plot is committed under* ``benchmarks/`` *yet*; the tables above are the committed results."]
                if importlib.util.find_spec("sb3_ve.plot") is not None:
                    lines += ["Plots are made with ``python -m sb3_ve.plot`` and appear here once committed."]
                lines += [""]
        container = nodes.container()
        lines = [line for chunk in lines for line in chunk.split("\n")]  # a StringList item is one line
        self.state.nested_parse(StringList(lines, source=self.get_source_info()[0]), self.content_offset, container)
        return container.children


# ---------------------------------------------------------------------------------------------- API check
def _documented_params(doc: str) -> set[str]:
    names = set()
    for line in doc.splitlines():
        line = line.strip()
        if line.startswith(":param "):
            names.add(line[len(":param ") :].split(":", 1)[0].split()[-1])
    return names


def _signature_params(obj: Any) -> list[str]:
    target = obj.__init__ if inspect.isclass(obj) else obj
    if inspect.isclass(obj) and obj.__init__ is object.__init__:
        # no __init__ of its own (a NamedTuple such as TaskRepresentation): the fields of __new__,
        # not object.__init__'s (*args, **kwargs)
        target = obj
    try:
        signature = inspect.signature(target)
    except (TypeError, ValueError):
        return []
    return [
        name
        for name, param in signature.parameters.items()
        if name not in ("self", "cls") and param.kind not in (param.VAR_POSITIONAL,)
    ]


def _public_objects() -> dict[str, Any]:
    """
    What the API reference must cover: every name exported (``__all__``) by ``sb3_ve``, ``sb3_ve.vesac``,
    ``sb3_ve.gcsl`` and ``sb3_ve.envs``, and every public class defined in any module of the package.
    """
    package = importlib.import_module(PACKAGE)
    found: dict[str, Any] = {}
    for module_name in PUBLIC_MODULES:
        module = importlib.import_module(module_name)
        for name in getattr(module, "__all__", []):
            found.setdefault(f"{module_name}.{name}", getattr(module, name))
    for info in pkgutil.walk_packages(package.__path__, f"{PACKAGE}."):
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if not name.startswith("_") and inspect.isclass(obj) and obj.__module__ == info.name:
                found.setdefault(f"{info.name}.{name}", obj)
    return found


def check_public_api(app: Sphinx, env: Any) -> None:
    """Warn for every public class/function missing from the API reference or missing a ``:param:``."""
    documented = set(env.get_domain("py").objects)
    seen: set[int] = set()
    for public_name, obj in _public_objects().items():
        name = public_name.rsplit(".", 1)[-1]
        if id(obj) in seen or inspect.ismodule(obj):
            continue
        seen.add(id(obj))
        if inspect.isclass(obj) or inspect.isfunction(obj):
            qualified = f"{obj.__module__}.{obj.__qualname__}"
            if qualified not in documented:
                logger.warning(f"public API: {public_name} ({qualified}) is not in the API reference")
                continue
            # a parameter passed on to an SB3 / gymnasium base class counts where that class documents it
            docs = [inspect.getdoc(obj) or ""] + [inspect.getdoc(base) or "" for base in getattr(obj, "__mro__", ())[1:]]
            params = set().union(*(_documented_params(doc) for doc in docs))
            missing = [p for p in _signature_params(obj) if p not in params]
            if missing:
                logger.warning(f"public API: {qualified} does not document the parameter(s) {missing}")
        elif name != "__version__" and not any(key.endswith(f".{name}") for key in documented):
            logger.warning(f"public API: {public_name} (a constant) is not in the API reference")


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_role("source", source_role)
    app.add_directive("benchmark-results", BenchmarkResults)
    app.connect("env-check-consistency", check_public_api)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
