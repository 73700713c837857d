"""README.md and docs/ stay true: every relative link resolves (anchors included), and every command-line
flag they show exists, on the ``gtsam-mamd`` command it is given to or in the ``bench/`` script named."""

from __future__ import annotations

import argparse
import ast
import re
from functools import lru_cache
from pathlib import Path

import pytest

from gtsam_mamd.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
#: Where a shell command ends: a pipe, a chain, a redirection or a comment.
COMMAND_END = re.compile(r"\s(\||&&|;|>|#)\s")


@lru_cache(maxsize=None)
def command_flags() -> dict[str, frozenset[str]]:
    """``gtsam-mamd`` command -> the option strings its parser accepts."""
    out = {}
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out[name] = frozenset(s for a in sub._actions for s in a.option_strings)
    return out


@lru_cache(maxsize=None)
def bench_flags(name: str) -> frozenset[str]:
    """The option strings of ``bench/NAME.py``'s ``add_argument`` calls (empty when there is no such script)."""
    path = ROOT / "bench" / f"{name}.py"
    if not path.is_file():
        return frozenset()
    flags = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_argument":
            flags.update(a.value for a in node.args if isinstance(a, ast.Constant) and str(a.value).startswith("-"))
    return frozenset(flags)


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {_slug(h) for h in re.findall(r"^#+ (.+)$", text, re.M)}


def _links(path: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return re.findall(r"\]\(([^)\s]+)\)", text)


def _code(path: Path) -> list[tuple[str, str]]:
    """``(code, paragraph)``: each line of the code blocks, and each inline code span with its paragraph."""
    text = path.read_text()
    out = [(line, block) for block in re.findall(r"```[a-z]*\n(.*?)```", text, re.S) for line in block.splitlines()]
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    for para in prose.split("\n\n"):
        out += [(span, para) for span in re.findall(r"`([^`\n]+)`", para)]
    return out


def _flags(args: str) -> list[str]:
    args = COMMAND_END.split(f" {args} ")[0]
    return [tok.split("=")[0] for tok in args.split() if tok.startswith("--") and len(tok) > 2]


def _problems(path: Path) -> list[str]:
    """Every flag in ``path`` that no command or named bench script accepts, described."""
    commands = command_flags()
    bad = []
    for code, para in _code(path):
        benches = re.findall(r"bench/(\w+)\.py", para)
        for m in re.finditer(r"gtsam-mamd (\w+)(.*)", code):
            if m.group(1).isupper():  # a placeholder, `gtsam-mamd COMMAND --help`
                continue
            if m.group(1) not in commands:
                bad.append(f"{code!r}: no command '{m.group(1)}'")
                continue
            bad += [f"{code!r}: gtsam-mamd {m.group(1)} has no {f}" for f in _flags(m.group(2))
                    if f not in commands[m.group(1)]]
        for m in re.finditer(r"python bench/(\w+)\.py(.*)", code):
            if m.group(1).isupper():
                continue
            known = bench_flags(m.group(1))
            if not known and not (ROOT / "bench" / f"{m.group(1)}.py").is_file():
                bad.append(f"{code!r}: no bench/{m.group(1)}.py")
            bad += [f"{code!r}: bench/{m.group(1)}.py has no {f}" for f in _flags(m.group(2)) if f not in known]
        if "gtsam-mamd " in code or "bench/" in code:
            continue
        first = code.split()[0] if code.split() else ""
        flags = _flags(code[len(first):] if first in commands or bench_flags(first) else code)
        if not flags or not (first in commands or bench_flags(first) or first.startswith("--")):
            continue
        # `fuse --watch` (a command), `agent --long` (a bench script, in benchmarks.md), `--viz-out FILE.rrd`
        candidates = [commands[first]] if first in commands else []
        candidates += [bench_flags(first)] if bench_flags(first) else []
        if first.startswith("--"):
            candidates = list(commands.values()) + [bench_flags(b) for b in benches]
        if not any(all(f in c for f in flags) for c in candidates):
            bad.append(f"{code!r}: no command{' or bench script' if benches else ''} accepts {', '.join(flags)}")
    return bad


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path):
    bad = []
    for link in _links(path):
        if re.match(r"[a-z]+:", link):
            continue
        target, _, anchor = link.partition("#")
        file = (path.parent / target).resolve() if target else path
        if not file.exists():
            bad.append(f"{link}: no {file.relative_to(ROOT) if ROOT in file.parents else file}")
        elif anchor and file.suffix == ".md" and anchor not in _anchors(file):
            bad.append(f"{link}: no heading '{anchor}' in {file.name}")
    assert not bad, f"{path.name}: broken links: {bad}"


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_flag_shown_exists(path):
    bad = _problems(path)
    assert not bad, f"{path.name}: " + "; ".join(bad)


def test_the_checks_catch_a_wrong_flag_and_link(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("See [a](missing.md) and [b](#nowhere).\n\n```bash\ngtsam-mamd fuse --agents a --nope 1\n```\n\n"
                   "Also `demo --quik`, `--viz-outt F`, `python bench/agent.py --longg`.\n\n# Here\n")
    assert _links(doc) == ["missing.md", "#nowhere"] and _anchors(doc) == {"here"}
    found = " ".join(_problems(doc))
    for flag in ("--nope", "--quik", "--viz-outt", "--longg"):
        assert flag in found, (flag, found)
    assert "has no --agents" not in found
