"""
The README works as written: its Python snippets run and print what the README says they print, its
Quickstart commands are where ``.ci/run`` looks for them, and its links point at files that exist.

Each ````python`` block of README.md runs in a subprocess, in a temporary directory, with its training
budget shrunk (the numbers in ``learn(...)``, ``learning_starts=...`` and an evaluation's ``n_episodes=...``
replaced; a printed label such as "on 20 random tasks" stays as written); the sentence before the
block promises what it prints ("It prints `success rate on 20 random tasks: x.xx`"), and the test checks
that line, with ``x.xx`` standing for a number, in the snippet's output.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"

#: the README's snippets, in order, by the heading above each, with their shrunk budgets:
#: (env steps of ``learn``, ``learning_starts``); learning_starts must exceed an episode (virtual goals and
#: HER need finished episodes): PointMaze_UMaze-v3 as the README makes it 100 steps, sb3_ve/PointMaze-U-v0 300
SHRUNK_BUDGETS = {
    "VESAC on a maze": (400, 250),
    "The buffer alone: DQN on BitFlippingEnv": (400, 100),
    "TD3 on the point-mass U-maze": (700, 650),
}
#: evaluation episodes of a shrunk snippet
EVAL_EPISODES = 3
#: the Quickstart commands ``.ci/run`` runs: the line after the first README line starting with "# N. "
QUICKSTART_MARKERS = {1: "examples/train_vesac_pointmaze.py", 2: "python -m pytest"}


@dataclass
class Snippet:
    heading: str
    prose: str  # the text between the heading and the code block
    code: str


def readme_snippets(text: str) -> list[Snippet]:
    """Every ````python`` block of a Markdown text, with the heading above it and the prose before it."""
    snippets: list[Snippet] = []
    heading, prose, code, in_code, fence = "", [], [], False, ""
    for line in text.splitlines():
        if in_code:
            if line.strip() == "```":
                if fence == "python":
                    snippets.append(Snippet(heading, "\n".join(prose), "\n".join(code) + "\n"))
                in_code, code, prose = False, [], []
            else:
                code.append(line)
        elif line.startswith("```"):
            in_code, fence = True, line[3:].strip()
        elif line.startswith("#"):
            heading, prose = line.lstrip("#").strip(), []
        else:
            prose.append(line)
    return snippets


def promised_output(snippet: Snippet) -> re.Pattern[str]:
    """The line the prose says the snippet prints ("prints `...`"), ``x.xx`` standing for a number."""
    match = re.search(r"prints `([^`]+)`", snippet.prose)
    assert match, f"README: the text before the snippet under {snippet.heading!r} must say what it prints (prints `...`)"
    return re.compile(re.escape(match.group(1)).replace(re.escape("x.xx"), r"\d\.\d\d"))


def shrink(code: str, timesteps: int, learning_starts: int) -> str:
    """The snippet with its ``learn`` budget and ``learning_starts`` replaced (each must occur once), evaluations shortened."""
    code, n_learn = re.subn(r"learn\(\s*[\d_]+", f"learn({timesteps}", code)
    code, n_starts = re.subn(r"learning_starts=[\d_]+", f"learning_starts={learning_starts}", code)
    assert (n_learn, n_starts) == (1, 1), "a README snippet needs one learn(N ...) and one learning_starts=N to shrink"
    return re.sub(r"n_episodes=[\d_]+", f"n_episodes={EVAL_EPISODES}", code)


SNIPPETS = {snippet.heading: snippet for snippet in readme_snippets(README.read_text())}


def test_every_snippet_is_tested():
    """Every Python block of the README has shrunk budgets here, and every one named here is in the README."""
    assert list(SNIPPETS) == list(SHRUNK_BUDGETS), (
        "the README's Python snippets (by the heading above each) differ from tests/test_readme.py's SHRUNK_BUDGETS: "
        "give a new snippet its own heading and budgets there"
    )
    for snippet in SNIPPETS.values():
        assert "torch.set_num_threads(1)" in snippet.code, f"{snippet.heading!r}: set torch.set_num_threads(1)"
        promised_output(snippet)


@pytest.mark.parametrize("heading", list(SHRUNK_BUDGETS))
def test_snippet_runs_and_prints_what_the_readme_says(heading, tmp_path):
    snippet = SNIPPETS[heading]
    code = shrink(snippet.code, *SHRUNK_BUDGETS[heading])
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    process = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert process.returncode == 0, f"{heading!r} failed:\n{process.stderr[-3000:]}"
    promised = promised_output(snippet)
    assert promised.search(process.stdout), (
        f"{heading!r} did not print {promised.pattern!r}; its last output:\n{process.stdout[-2000:]}"
    )


def test_quickstart_commands_are_where_ci_reads_them():
    """``.ci/run`` runs the line after the first line starting with '# N. ': in a bash block of the Quickstart."""
    lines = README.read_text().splitlines()
    start = lines.index("## Quickstart")
    end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("## "))
    for number, marker in QUICKSTART_MARKERS.items():
        tagged = [i for i, line in enumerate(lines) if line.startswith(f"# {number}. ")]
        assert tagged, f"README: no '# {number}. ' comment for .ci/run"
        first = tagged[0]
        assert start < first < end, f"README: the first '# {number}. ' line is outside the Quickstart section"
        fences = [line for line in lines[start:first] if line.startswith("```")]
        assert fences and fences[-1] == "```bash", f"README: Quickstart command {number} is not in a bash block"
        command = lines[first + 1]
        assert command.startswith("pip install torch==2.13.0 && pip install -e ") and marker in command, command


def test_links_point_at_files():
    """Every relative Markdown link of the README names a file or folder of the repository."""
    links = re.findall(r"\]\(([^)\s]+)\)", README.read_text())
    relative = [link.split("#")[0] for link in links if not re.match(r"[a-z]+://", link) and not link.startswith("#")]
    assert relative, "README: no relative links found"
    missing = [link for link in relative if not (REPO / link).exists()]
    assert not missing, f"README links to missing files: {missing}"
