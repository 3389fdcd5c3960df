"""The documentation cannot rot: its examples run, its links resolve, its tables are generated.

Every ```python block of README.md and docs/ runs here, each in a fresh namespace (the
examples use small durations so that they run in seconds); every relative link of the
Markdown files points to an existing file; the README's leaderboard block is the generated
docs/results/leaderboard.md; and refresh_docs copies a comparison's tables as it says.
The site itself is built with warnings as errors by scripts/docs.sh (in CI: .ci/run).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
MARKDOWN = [README, *sorted(p for p in DOCS.rglob("*.md") if "_build" not in p.parts)]
FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)
# [text](target) and ![alt](target), not inside code spans; the target up to a space or ")".
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _examples() -> list[tuple[str, str]]:
    found = []
    for path in MARKDOWN:
        text = path.read_text()
        for i, match in enumerate(FENCE.finditer(text)):
            line = text[: match.start()].count("\n") + 1
            found.append((f"{path.relative_to(ROOT)}:{line}#{i}", match.group(1)))
    return found


EXAMPLES = _examples()


def test_there_are_examples_to_run():
    assert any(name.startswith("README.md") for name, _ in EXAMPLES)
    assert len(EXAMPLES) >= 5


@pytest.mark.parametrize("name,code", EXAMPLES, ids=[name for name, _ in EXAMPLES])
def test_python_example_runs(name, code, tmp_path, monkeypatch):
    # A fresh namespace per example, run from a scratch folder so nothing lands in the checkout;
    # environment variables an example sets (a datasets folder) are undone by monkeypatch.
    monkeypatch.chdir(tmp_path)
    environ = dict(os.environ)
    try:
        exec(compile(code, name, "exec"), {"__name__": "__docs_example__"})  # noqa: S102
    finally:
        os.environ.clear()
        os.environ.update(environ)


def test_readme_example_prints_the_detection_it_claims(capsys):
    code = next(code for name, code in EXAMPLES if name.startswith("README.md"))
    exec(compile(code, "README.md", "exec"), {"__name__": "__docs_example__"})  # noqa: S102
    detection, isolation = capsys.readouterr().out.split()
    # Motor 1 fails at 5 s; the monitor samples every 1 ms and fires within 2 samples.
    assert 5.0 < float(detection) <= 5.002
    assert isolation == "joint_1"


def _relative_links(path: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)  # not inside code blocks
    text = re.sub(r"`[^`\n]*`", "", text)  # nor code spans
    targets = []
    for target in LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL (https:, mailto:) or an anchor on the same page
        targets.append(target.split("#", 1)[0])
    return targets


@pytest.mark.parametrize("path", MARKDOWN, ids=[str(p.relative_to(ROOT)) for p in MARKDOWN])
def test_relative_links_point_to_existing_files(path):
    missing = [t for t in _relative_links(path) if not (path.parent / t).exists()]
    assert not missing, f"{path.relative_to(ROOT)} links to missing files: {missing}"


def _heading_anchors(path: Path) -> set[str]:
    """The anchors of a page's headings, as MyST (``myst_heading_anchors``) and GitHub make them.

    Lower case, punctuation but ``-`` and ``_`` dropped, spaces as ``-``.
    """
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.S | re.M)
    anchors = set()
    for heading in re.findall(r"^#{1,6} (.+)$", text, re.M):
        plain = re.sub(r"[`*]", "", heading).strip().lower()
        anchors.add(re.sub(r"[^\w\- ]", "", plain).replace(" ", "-"))
    return anchors


@pytest.mark.parametrize("path", MARKDOWN, ids=[str(p.relative_to(ROOT)) for p in MARKDOWN])
def test_links_to_a_section_name_one_of_its_headings(path):
    # Sphinx checks the site's anchors; this checks them as GitHub shows the pages (the README
    # is not part of the site).
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)
    broken = []
    for target in LINK.findall(text):
        page, _, anchor = target.partition("#")
        if not anchor or re.match(r"[a-z][a-z0-9+.-]*:", target):
            continue
        linked = path if not page else path.parent / page
        if linked.suffix == ".md" and anchor not in _heading_anchors(linked):
            broken.append(target)
    assert not broken, f"{path.relative_to(ROOT)} links to missing sections: {broken}"


def test_readme_is_short():
    assert len(README.read_text().splitlines()) < 150


def _readme_block() -> str:
    from flexarm_gym.scripts.refresh_docs import README_END, README_START

    text = README.read_text()
    return text[text.index(README_START) + len(README_START) : text.index(README_END)].strip()


def test_readme_leaderboard_is_the_generated_table():
    generated = (DOCS / "results" / "leaderboard.md").read_text().strip()
    assert _readme_block() == generated
    assert generated.startswith("*Generated by `flexarm-compare`")


def _fake_comparison(folder: Path, leaderboard: str | None, split: bool = False) -> Path:
    """A finished comparison folder with the summary sections refresh_docs reads.

    ``split``: as flexarm-compare writes them, the long tables in details.md beside summary.md.
    """
    from flexarm_gym.scripts.refresh_docs import HEADLINE_PREFIX, SUMMARY_SECTIONS

    folder.mkdir()
    parts = ["# Policy comparison", ""]
    for i, heading in enumerate(SUMMARY_SECTIONS.values()):
        parts += [heading, "", f"| table | {i} |", "|---|---|", f"| row | {i} |", ""]
    parts += [f"{HEADLINE_PREFIX}method_a", "", "| criterion | met |", "|---|---|", "| x | yes |"]
    parts += [
        "",
        f"{HEADLINE_PREFIX}method_b",
        "",
        "| criterion | met |",
        "|---|---|",
        "| y | no |",
    ]
    files = ["summary.md"]
    if split:
        (folder / "summary.md").write_text("# Policy comparison\n\nthe leaderboard\n")
        (folder / "details.md").write_text("\n".join(parts) + "\n")
        files.append("details.md")
    else:
        (folder / "summary.md").write_text("\n".join(parts) + "\n")
    if leaderboard is not None:
        (folder / "leaderboard.md").write_text(leaderboard)
        files.append("leaderboard.md")
    manifest = {
        "program": "flexarm-compare",
        "finished": True,
        "files": files,
        "git": {"commit": "0123456789abcdef", "dirty": False, "reason": None},
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


@pytest.mark.parametrize(
    ("with_leaderboard", "split"), [(True, False), (False, False), (True, True)]
)
def test_refresh_docs_copies_the_tables_with_their_origin(tmp_path, with_leaderboard, split):
    from flexarm_gym.scripts import refresh_docs

    board = "| method | score |\n|---|---|\n| pd | 1 |\n" if with_leaderboard else None
    compare = _fake_comparison(tmp_path / "compare", board, split)
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{refresh_docs.README_START}\nold\n{refresh_docs.README_END}\nend\n")
    tables = refresh_docs.main(
        ["--compare", str(compare), "--docs", str(tmp_path / "docs"), "--readme", str(readme)]
    )
    results = tmp_path / "docs" / "results"
    # docs/conf.py excludes results/[!i]*.md from the pages: a table named i... would be a page.
    assert not any(name.startswith("i") for name in tables)
    for name, text in tables.items():
        assert (results / f"{name}.md").read_text() == text
    source = "summary.md and details.md" if split else "summary.md"
    header = f"*Generated by `flexarm-compare` ({source}) at commit `0123456789`"
    assert tables["per_policy"].startswith(header)
    assert "| row | 0 |" in tables["per_policy"] and "| row | 1 |" not in tables["per_policy"]
    leaderboard = tables["leaderboard"]
    if with_leaderboard:
        assert "(leaderboard.md)" in leaderboard and "| pd | 1 |" in leaderboard
    else:  # the headline claim of the first method stands in
        assert "method_a" in leaderboard and "| x | yes |" in leaderboard
        assert "| y | no |" not in leaderboard
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith(f"{refresh_docs.README_END}\nend\n")
    assert "old" not in text and leaderboard.strip() in text
    assert tables["policies"].startswith(
        "*Generated by `python -m flexarm_gym.scripts.list_policies`"
    )


def test_refresh_docs_refuses_an_unfinished_comparison_and_writes_nothing(tmp_path, capsys):
    from flexarm_gym.scripts import refresh_docs

    compare = _fake_comparison(tmp_path / "compare", None)
    manifest = json.loads((compare / "manifest.json").read_text())
    (compare / "manifest.json").write_text(json.dumps({**manifest, "finished": False}))
    readme = tmp_path / "README.md"
    shutil.copy(README, readme)
    argv = ["--compare", str(compare), "--docs", str(tmp_path / "docs"), "--readme", str(readme)]
    from flexarm_gym.agents.experiments import cli as _cli

    assert _cli.run(refresh_docs.main, argv) == 2
    assert "holds no finished flexarm-compare run" in capsys.readouterr().err
    assert readme.read_text() == README.read_text()
    assert not (tmp_path / "docs").exists()


def test_readme_env_card_says_what_the_env_docstring_says():
    from flexarm_gym import FlexarmEnv

    doc = " ".join(FlexarmEnv.__doc__.split())
    card = README.read_text().split("## The env", 1)[1].split("\n## ", 1)[0]
    for fact in ("Box(-1, 1, (2,), float32)", "Box(-1000, 1000, float32)", "50 rad/s", "100 rad"):
        assert fact in card and fact in doc, fact
    env = FlexarmEnv()
    assert env.action_space.shape == (2,) and env.observation_space.shape == (12,)
    assert tuple(env.torque_limit) == (15.0, 10.0)
    assert round(env.duration / env.control_period) == 15_000


def test_readme_commands_exist():
    commands = re.findall(r"^bash (scripts/\S+\.sh)", README.read_text(), re.M)
    assert set(commands) == {"scripts/main.sh", "scripts/test.sh", "scripts/docs.sh"}
    assert all((ROOT / c).exists() for c in commands)


def test_refresh_docs_copies_each_commands_table_under_its_command_line(tmp_path, capsys):
    from flexarm_gym.scripts import refresh_docs

    results = tmp_path / "results"
    run = results / "calibration_noisy_observer"
    run.mkdir(parents=True)
    (run / "calibration.md").write_text("| | base + 3 sigma(t) |\n|---|---|\n| x | 1 |\n")
    manifest = {
        "program": "flexarm-calibrate", "finished": True, "files": ["calibration.md"],
        "argv": ["/somewhere/.venv/bin/flexarm-calibrate", "--preset", "noisy-observer"],
        "git": {"commit": "fedcba9876543210", "dirty": False}, "ended_utc": "2026-12-22T03:00Z",
    }  # fmt: skip
    (run / "manifest.json").write_text(json.dumps(manifest))
    diagnosis = results / "sensor_diagnosis_full"
    diagnosis.mkdir()
    (diagnosis / "diagnosis_full.md").write_text("| rate | k |\n|---|---|\n")
    unfinished = {**manifest, "finished": False, "files": ["diagnosis_full.md"]}
    (diagnosis / "manifest.json").write_text(json.dumps(unfinished))
    docs = tmp_path / "docs"
    (docs / "results").mkdir(parents=True)
    (docs / "results" / "diagnosis_full.md").write_text("the table of an earlier run\n")
    argv = ["--no-compare", "--results", str(results), "--docs", str(docs)]
    tables = refresh_docs.main([*argv, "--readme", str(tmp_path / "absent.md")])
    text = (docs / "results" / "calibration_noisy_observer.md").read_text()
    assert text == tables["calibration_noisy_observer"]
    assert text.startswith(
        "*Generated by `flexarm-calibrate --preset noisy-observer` (calibration.md) at commit "
        "`fedcba9876` on 2026-12-22;"
    )
    assert text.endswith("| x | 1 |\n")
    # An unfinished run's table is not copied: the earlier one stays.
    assert (docs / "results" / "diagnosis_full.md").read_text() == "the table of an earlier run\n"
    assert "kept " in capsys.readouterr().out and "leaderboard" not in tables
    # A table of a sub-folder (the recovery guide's comparisons) goes into the same sub-folder
    # of docs/results, under its header and its title line.
    recovery = results / "recovery" / "heldout_4242"
    recovery.mkdir(parents=True)
    (recovery / "summary.md").write_text("# Policy comparison\n\n| m | s |\n|---|---|\n")
    compare = {**manifest, "program": "flexarm-compare", "files": ["summary.md"],
               "argv": ["/v/bin/flexarm-compare", "--seed", "4242", "--out", str(recovery)]}  # fmt: skip
    (recovery / "manifest.json").write_text(json.dumps(compare))
    tables = refresh_docs.main([*argv, "--readme", str(tmp_path / "absent.md")])
    text = (docs / "results" / "recovery" / "heldout_4242.md").read_text()
    assert text == tables["recovery/heldout_4242"]
    assert text.startswith("*Generated by `flexarm-compare --seed 4242 --out ")
    title = refresh_docs.COMMAND_TITLES["recovery/heldout_4242"]
    assert f"\n\n**{title}**\n\n| m | s |" in text and "# Policy comparison" not in text
    script = {
        **manifest,
        "argv": ["/x/flexarm_gym/scripts/sensor_diagnosis.py", "--per-group", "5"],
    }
    assert refresh_docs.command_line(script) == (
        "python -m flexarm_gym.scripts.sensor_diagnosis --per-group 5"
    )


def test_every_command_table_the_guides_include_is_generated():
    from flexarm_gym.scripts.refresh_docs import COMMAND_TABLES, SUMMARY_SECTIONS

    generated = {*COMMAND_TABLES, *SUMMARY_SECTIONS, "leaderboard", "headline_criteria", "policies"}
    for page in (ROOT / "docs").rglob("*.md"):
        # (a table in a sub-folder of docs/results, such as recovery/, is named with it)
        for name in re.findall(r"```\{include\} (?:\.\./results/)?([\w/]+)\.md", page.read_text()):
            assert name in generated, (page, name)
            assert (ROOT / "docs" / "results" / f"{name}.md").exists(), (page, name)


def test_a_commands_headings_become_bold_lines_inside_the_page():
    from flexarm_gym.scripts.refresh_docs import without_headings

    text = "# Case studies\n\nintro\n\n## Fault identification\n\n| a |\n|---|\n"
    assert without_headings(text) == "intro\n\n**Fault identification**\n\n| a |\n|---|"


def _modules_with_doctests() -> list[str]:
    """The package's modules whose docstrings hold a ``>>>`` example (the API pages show them)."""
    # The repository's folders and the sub-packages they install as.
    roots = {
        "flexarm_gym": ROOT / "flexarm_gym",
        "flexarm_gym.wrappers": ROOT / "wrappers",
        "flexarm_gym.agents": ROOT / "agents",
        "flexarm_gym.scripts": ROOT / "scripts",
    }
    names = []
    for package, root in roots.items():
        for path in sorted(root.rglob("*.py")):
            if ">>> " in path.read_text() and path.name != "test_docs.py":
                parts = path.relative_to(root).with_suffix("").parts
                names.append(".".join((package, *parts)).removesuffix(".__init__"))
    return names


@pytest.mark.parametrize("module", _modules_with_doctests())
def test_docstring_examples_run(module):
    # The API reference renders the docstrings: their examples are documentation too.
    import doctest
    import importlib

    tests = doctest.DocTestFinder().find(importlib.import_module(module))
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for test in tests:
        runner.run(test)
    assert sum(len(t.examples) for t in tests) > 0
    assert runner.failures == 0, f"{module}: {runner.failures} docstring example(s) failed"


def test_the_docstring_examples_are_found():
    assert "flexarm_gym.envs.sb3_adapter" in _modules_with_doctests()


BASH_FENCE = re.compile(r"^```bash\n(.*?)^```", re.S | re.M)
# A command of the project as the docs write it: a console script or `python -m <module>`.
PROGRAM = re.compile(
    r"^(?:\.venv/bin/)?(?:(flexarm-[a-z-]+)|(?:python -m )(flexarm_gym\.[\w.]+))\b"
)


def _documented_commands() -> list[tuple[str, str, list[str]]]:
    """Every command line of the project in a ```bash block: (where, program, arguments).

    Continuation lines are joined, comments dropped and the block's shell variables
    (``H=...``) substituted; a line with a placeholder (``<...>``) is left out.
    """
    import shlex

    found = []
    for path in MARKDOWN:
        text = path.read_text()
        for block in BASH_FENCE.finditer(text):
            line_no = text[: block.start()].count("\n") + 2
            variables: dict[str, str] = {}
            for line in block.group(1).replace("\\\n", " ").splitlines():
                words = shlex.split(line, comments=True)
                if len(words) == 1 and re.fullmatch(r"[A-Z_]+=\S+", words[0]):
                    name, _, value = words[0].partition("=")
                    variables[name] = value
                    continue
                match = PROGRAM.match(line.strip())
                if not match or "<" in line:
                    continue
                words = [re.sub(r"\$(\w+)", lambda m, v=variables: v[m.group(1)], w) for w in words]
                start = 1 if match.group(1) else 3  # after the program or `python -m module`
                where = f"{path.relative_to(ROOT)}:{line_no}"
                found.append((where, match.group(1) or match.group(2), words[start:]))
    return found


def _main_of(program: str):
    """The ``main(argv)`` a console script (pyproject's entry point) or a module runs."""
    import importlib
    import tomllib

    if program.startswith("flexarm-"):
        scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
        module, _, entry = scripts[program].partition(":")
        return getattr(importlib.import_module(module), entry.replace("cli", "main"))
    return importlib.import_module(program).main


DOCUMENTED_COMMANDS = _documented_commands()


def test_the_documented_commands_are_found():
    programs = {program for _, program, _ in DOCUMENTED_COMMANDS}
    assert {"flexarm-compare", "flexarm-fdi-benchmark", "flexarm-benchmark"} <= programs
    assert "flexarm_gym.scripts.sensor_diagnosis" in programs


@pytest.mark.parametrize(
    "where,program,argv", DOCUMENTED_COMMANDS, ids=[w for w, _, _ in DOCUMENTED_COMMANDS]
)
def test_a_documented_command_line_is_accepted(where, program, argv, tmp_path, monkeypatch):
    # Every command the docs show runs its program's own argument parsing (the options exist,
    # their values are taken), stopped right after it: the runs themselves take minutes.
    import argparse

    class Parsed(Exception):
        pass

    parse_args = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        raise Parsed(parse_args(self, args, namespace))

    monkeypatch.chdir(tmp_path)  # an --out is checked for writability, never created
    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    try:
        _main_of(program)(argv)
    except Parsed:
        return
    except SystemExit as refused:
        pytest.fail(f"{where}: `{program} {' '.join(argv)}` is refused (exit {refused.code})")
    pytest.fail(f"{where}: `{program}` ran without parsing its arguments")
