"""Copy the tables the commands generated into docs/results/ and the README's leaderboard.

    python -m flexarm_gym.scripts.refresh_docs            # after bash scripts/main.sh
    python -m flexarm_gym.scripts.refresh_docs --compare /tmp/compare_results
    python -m flexarm_gym.scripts.refresh_docs --no-compare   # the other commands' tables only

No number in the documentation's result tables is typed by hand: each file of
``docs/results/`` is a table cut from a command's output, under a header line naming the
command, the output file and the git commit of the code that made it (from the output
folder's manifest). The comparison's ``leaderboard.md`` becomes ``docs/results/leaderboard.md``
and replaces the README's block between ``<!-- leaderboard:start -->`` and
``<!-- leaderboard:end -->``; without a ``leaderboard.md`` (a comparison from before it was
written) the headline claim's first criteria table of ``summary.md`` stands in. The shipped
policies' table is :func:`flexarm_gym.scripts.list_policies.table` at the checkout's commit.

The other commands' tables (:data:`COMMAND_TABLES`: the case studies, the calibration, the
diagnosis evaluation, the terminations, the benchmark, its cold start and its A/B against
an earlier commit, the FDI quick leaderboard, the training benchmark, the plant realism's
residual table and the recovery
guide's comparisons) are the markdown files those commands write into their output folders
under ``--results``; each is copied when its folder holds a finished run (its manifest),
under a line naming the command as it was run (its arguments say when a run was smaller
than the default), the commit and the day; a table whose run is not there is left as it is.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.outputs import (
    MANIFEST,
    git_state,
    read_manifest,
    run_is_finished,
)
from flexarm_gym.scripts import list_policies

ROOT = Path(__file__).resolve().parent.parent
README_START = "<!-- leaderboard:start -->"
README_END = "<!-- leaderboard:end -->"

#: docs/results/<name>.md <- the section of the comparison's summary.md under this heading.
SUMMARY_SECTIONS = {
    "per_policy": "## Per policy (random suite)",
    "paper_cases": "## Paper cases: post-onset RMSE (rad)",
    "protocol_iqm": "### IQM score (rad) by group, 95 % CI over runs",
    "protocol_iqm_scenarios": "### IQM score (rad) by group, 95 % CI over runs + scenarios",
    "terminated": "### Terminated episodes by group",
    "probability_of_improvement": (
        "### Probability of improvement P(X better than Y), 95 % CI over runs"
    ),
    "paired": (
        "### Paired per-scenario differences X - Y of the run-mean scores (rad, all scenarios)"
    ),
}
#: docs/results/<name>.md <- (the output folder under --results, the markdown file the command
#: wrote there, the run's manifest). The commands the guides show write these folders:
#: ``flexarm-case-studies --out results/case_studies`` (and ``--identification`` into
#: ``results/case_studies_identification``, with ``--sensing noisy-observer --draws 5`` into
#: ``results/case_studies_identification_noisy``), ``flexarm-calibrate --preset noisy-observer --out
#: results/calibration_noisy_observer`` and the full-state study into
#: ``results/calibration_full_state``, ``python -m flexarm_gym.scripts.sensor_diagnosis``
#: (``--setting full`` into ``results/sensor_diagnosis_full``, ``--setting noisy-observer``
#: into ``results/sensor_diagnosis_noisy_observer``),
#: ``flexarm-terminations --compare results/compare`` (its scenarios, per-method and sweep
#: tables), ``flexarm-fdi-benchmark --quick --out results/fdi-quick`` and ``--out results/fdi``,
#: ``python -m flexarm_gym.scripts.train_benchmark``, ``flexarm-benchmark``,
#: ``flexarm-benchmark --cold-start``, ``python -m flexarm_gym.scripts.speed_ab`` and
#: ``flexarm-plant-realism --duration 30 --out results/plant_realism``. The recovery
#: guide's tables (``recovery/<name>``) are the
#: summaries of the comparisons and the termination run its section names, each written with
#: ``--out results/recovery/<name>``.
COMMAND_TABLES: dict[str, tuple[str, str, str]] = {
    "case_studies": ("case_studies", "case_studies.md", MANIFEST),
    "case_studies_identification": (
        "case_studies_identification", "case_studies.md", MANIFEST,
    ),
    "case_studies_identification_noisy": (
        "case_studies_identification_noisy", "case_studies.md", MANIFEST,
    ),
    "calibration_noisy_observer": ("calibration_noisy_observer", "calibration.md", MANIFEST),
    "calibration_full_state": ("calibration_full_state", "calibration.md", MANIFEST),
    "diagnosis_full": ("sensor_diagnosis_full", "diagnosis_full.md", MANIFEST),
    "diagnosis_noisy_observer": (
        "sensor_diagnosis_noisy_observer", "diagnosis_noisy-observer.md", MANIFEST,
    ),
    "terminations": ("terminations", "scenarios.md", MANIFEST),
    "terminations_methods": ("terminations", "methods.md", MANIFEST),
    "terminations_sweeps": ("terminations", "sweeps.md", MANIFEST),
    "benchmark": (".", "benchmark.md", "benchmark.manifest.json"),
    "cold_start": (".", "cold_start.md", "cold_start.manifest.json"),
    "speed_ab": ("speed_ab", "speed_ab.md", MANIFEST),
    "cold_start_ab": ("cold_ab", "speed_ab.md", MANIFEST),
    "fdi_quick_leaderboard": ("fdi-quick", "leaderboard.md", MANIFEST),
    "fdi_leaderboard": ("fdi", "leaderboard.md", MANIFEST),
    "train_benchmark": ("train_benchmark", "train_benchmark.md", MANIFEST),
    "plant_realism": ("plant_realism", "plant_realism.md", MANIFEST),
    "recovery/heldout_4242": ("recovery/heldout_4242", "summary.md", MANIFEST),
    "recovery/heldout_1201": ("recovery/heldout_1201", "summary.md", MANIFEST),
    "recovery/project_suite": ("recovery/project_suite", "summary.md", MANIFEST),
    "recovery/terminations_4242": ("recovery/terminations_4242", "summary.md", MANIFEST),
    "recovery/heldout_1201_handback": ("recovery/heldout_1201_handback", "summary.md", MANIFEST),
    "recovery/project_suite_handback": ("recovery/project_suite_handback", "summary.md", MANIFEST),
    # The release at an identified drift (+shield_arm_drift) on both suites.
    "recovery/project_suite_drift": ("recovery/project_suite_drift", "summary.md", MANIFEST),
    "recovery/heldout_2212_drift": ("recovery/heldout_2212_drift", "summary.md", MANIFEST),
    "recovery/terminations_project_drift": (
        "recovery/terminations_project_drift", "methods.md", MANIFEST,
    ),
    # One-seed large-batch trainings scored by flexarm-compare (training guide).
    "large_batch/run_a": ("large_batch/run_a", "leaderboard.md", MANIFEST),
    "large_batch/run_b": ("large_batch/run_b", "leaderboard.md", MANIFEST),
    "large_batch/run_c": ("large_batch/run_c", "leaderboard.md", MANIFEST),
    "large_batch/run_d": ("large_batch/run_d", "leaderboard.md", MANIFEST),
    "large_batch/run_d_s1": ("large_batch/run_d_s1", "leaderboard.md", MANIFEST),
    # Two-seed large-batch trainings (f: d with a fixed validation set; g: 10 epochs; h: a
    # three times larger learning rate; i: 3 epochs).
    "large_batch/run_f": ("large_batch/run_f", "leaderboard.md", MANIFEST),
    "large_batch/run_g": ("large_batch/run_g", "leaderboard.md", MANIFEST),
    "large_batch/run_h": ("large_batch/run_h", "leaderboard.md", MANIFEST),
    "large_batch/run_i": ("large_batch/run_i", "leaderboard.md", MANIFEST),
    # Session 12: j (64 envs x 64 steps), k (10 epochs with target_kl 0.02), l (32 envs x
    # 128 steps), and j's and k's throughput beside f's.
    "large_batch/run_j": ("large_batch/run_j", "leaderboard.md", MANIFEST),
    "large_batch/run_k": ("large_batch/run_k", "leaderboard.md", MANIFEST),
    "large_batch/run_l": ("large_batch/run_l", "leaderboard.md", MANIFEST),
    "large_batch/train_benchmark_jk": (
        "large_batch/train_benchmark_jk", "train_benchmark.md", MANIFEST,
    ),
    "large_batch/train_benchmark_l": (
        "large_batch/train_benchmark_l", "train_benchmark.md", MANIFEST,
    ),
    # The release at a drift reading held at most 3 s (2 s), +shield_arm_dr3/dr2 at b8b97ee.
    "recovery/project_suite_drift_limit": (
        "recovery/project_suite_drift_limit", "summary.md", MANIFEST,
    ),
}  # fmt: skip
#: A bold line under the header of the tables whose command's own text does not say which
#: run it is (the recovery guide shows several comparisons' summaries).
COMMAND_TITLES = {
    "recovery/heldout_4242": "Held-out suite, seed 4242 (16 random scenarios)",
    "recovery/heldout_1201": "Held-out suite, seed 1201 (16 random scenarios)",
    "recovery/project_suite": (
        "The project's suite (bash scripts/main.sh's: 50 random scenarios, seed 0, and the "
        "recovery group)"
    ),
    "recovery/terminations_4242": "Terminated episodes, held-out seed 4242",
    "recovery/heldout_1201_handback": (
        "Held-out suite, seed 1201 (16 random scenarios), with the hand-back at the first onset"
    ),
    "recovery/project_suite_handback": (
        "The project's suite (50 random scenarios, seed 0, and the recovery group), with the "
        "hand-back at the first onset"
    ),
    "recovery/project_suite_drift": (
        "The project's suite (50 random scenarios, seed 0, and the recovery group), with the "
        "release at an identified drift (+shield_arm_drift)"
    ),
    "recovery/terminations_project_drift": (
        "Terminated episodes per method, the project's suite, with +shield_arm_drift"
    ),
    "recovery/project_suite_drift_limit": (
        "The project's suite (50 random scenarios, seed 0, and the recovery group), with the "
        "release at a drift reading held at most 3 s or 2 s (+shield_arm_dr3, +shield_arm_dr2, "
        "at b8b97ee)"
    ),
    "recovery/heldout_2212_drift": (
        "Held-out suite, seed 2212 (16 random scenarios, drawn after training), with the "
        "release at an identified drift (+shield_arm_drift)"
    ),
}
#: The tables of COMMAND_TABLES that are one section of their file: from this heading on (the
#: identification runs' case_studies.md repeats the case studies' own tables before it).
COMMAND_SECTIONS = {
    "case_studies_identification": "## Fault identification",
    "case_studies_identification_noisy": "## Fault identification",
}
#: The headline claim's criteria, one section per method; the first stands in for the
#: leaderboard when the comparison wrote none.
HEADLINE_PREFIX = "### The headline claim's criteria for "


def sections(markdown: str) -> dict[str, str]:
    """Every heading of a markdown text and the body under it, up to the next heading.

    Args:
        markdown: The text.

    Returns:
        ``{heading line: body}`` in order, the body stripped of surrounding blank lines.
        A body stops at the next heading of any level, so a section's sub-sections are
        sections of their own.
    """
    found: dict[str, str] = {}
    heading, body = None, []
    for line in markdown.splitlines():
        if re.match(r"#{1,6} ", line):
            if heading is not None:
                found[heading] = "\n".join(body).strip("\n")
            heading, body = line.rstrip(), []
        else:
            body.append(line)
    if heading is not None:
        found[heading] = "\n".join(body).strip("\n")
    return found


def made_by(command: str, source: str, git: dict | None, day: str | None = None) -> str:
    """The header line of a generated table: the command, its output file and the commit.

    Args:
        command: The command as run.
        source: The output file(s) the table is cut from.
        git: The run's git state (``commit``, ``dirty``), from its manifest.
        day: The day the run ended (``YYYY-MM-DD``), if known.
    """
    if not git or not git.get("commit"):
        commit = "an unknown commit"
    else:
        commit = f"commit `{git['commit'][:10]}`"
        if git.get("dirty"):
            commit += " (with local changes)"
    when = f" on {day}" if day else ""
    return (
        f"*Generated by `{command}` ({source}) at {commit}{when}; copied here by "
        f"`python -m flexarm_gym.scripts.refresh_docs`.*"
    )


def command_line(manifest: dict) -> str:
    """The command a manifest's run was started with, as a user types it.

    The console script's name (or ``python -m flexarm_gym.scripts.<module>`` for a script
    run as a file or module) and the arguments as given, without the interpreter's path.
    """
    argv = [str(a) for a in manifest.get("argv") or []]
    program = str(manifest.get("program") or "?")
    if argv and argv[0].endswith(".py"):
        program = f"python -m flexarm_gym.scripts.{Path(argv[0]).stem}"
    elif argv and Path(argv[0]).name.startswith("flexarm-"):
        program = Path(argv[0]).name
    return " ".join([program, shlex.join(argv[1:])]).strip() if argv else program


def command_tables(results: Path) -> tuple[dict[str, str], list[str]]:
    """The tables of :data:`COMMAND_TABLES` whose runs are in ``results``, each under its header.

    Args:
        results: The folder the commands wrote their output folders into (``results/``).

    Returns:
        ``{name: markdown}`` of the tables found, and the names of those whose folder holds no
        finished run (left as they are).
    """
    found: dict[str, str] = {}
    missing: list[str] = []
    for name, (folder, file, manifest_name) in COMMAND_TABLES.items():
        where = results / folder
        manifest = read_manifest(where, manifest_name)
        if not run_is_finished(where, manifest_name) or not (where / file).exists():
            missing.append(name)
            continue
        day = str(manifest.get("ended_utc") or "")[:10] or None
        header = made_by(command_line(manifest), file, manifest.get("git"), day)
        text = (where / file).read_text()
        section = COMMAND_SECTIONS.get(name)
        if section is not None and section in text:
            text = text[text.index(section) :]
        title = f"**{COMMAND_TITLES[name]}**\n\n" if name in COMMAND_TITLES else ""
        found[name] = f"{header}\n\n{title}{without_headings(text)}\n"
    return found, missing


def without_headings(markdown: str) -> str:
    """A command's markdown as a part of a page: its title dropped, its headings bold lines.

    The page that includes it has its own sections; a table's ``# Case studies`` or
    ``## Fault identification`` would add sections of its own to that page.
    """
    lines = []
    for line in markdown.strip().splitlines():
        match = re.match(r"(#{1,6}) (.+)", line)
        if match and len(match.group(1)) == 1:
            continue
        lines.append(f"**{match.group(2).strip()}**" if match else line)
    return "\n".join(lines).strip()


def comparison_tables(compare: Path) -> dict[str, str]:
    """The generated tables of a finished comparison folder, each under its header line.

    Args:
        compare: The folder ``flexarm-compare --out`` wrote (``results/compare/``).

    Returns:
        ``{name: markdown}`` for ``docs/results/<name>.md``: ``leaderboard`` and the
        sections of :data:`SUMMARY_SECTIONS` and ``headline_criteria``.

    Raises:
        ValueError: If the folder holds no finished comparison, or its summary lacks a
            section.
    """
    if not run_is_finished(compare):
        raise ValueError(f"--compare {str(compare)!r} holds no finished flexarm-compare run")
    manifest = read_manifest(compare) or {}
    git = manifest.get("git")
    # summary.md opens with the leaderboard; the long tables are in details.md beside it.
    summary = sections((compare / "summary.md").read_text())
    details = compare / "details.md"
    if details.exists():
        summary |= sections(details.read_text())
    source = "summary.md and details.md" if details.exists() else "summary.md"
    tables: dict[str, str] = {}

    def header(source: str) -> str:
        return made_by("flexarm-compare", source, git)

    for name, heading in SUMMARY_SECTIONS.items():
        if heading not in summary:
            raise ValueError(f"{compare} ({source}) has no section {heading!r}")
        tables[name] = f"{header(source)}\n\n{summary[heading]}\n"
    headlines = [h for h in summary if h.startswith(HEADLINE_PREFIX)]
    if not headlines:
        raise ValueError(f"{compare} ({source}) has no {HEADLINE_PREFIX.strip()!r} section")
    tables["headline_criteria"] = f"{header(source)}\n\n" + "\n\n".join(
        f"**{h.removeprefix(HEADLINE_PREFIX)}**\n\n{summary[h]}" for h in headlines
    ) + "\n"  # fmt: skip
    leaderboard = compare / "leaderboard.md"
    if leaderboard.exists():
        tables["leaderboard"] = f"{header('leaderboard.md')}\n\n{leaderboard.read_text().strip()}\n"
    else:
        first = headlines[0]
        tables["leaderboard"] = (
            f"{header('summary.md, the headline claim for ' + first.removeprefix(HEADLINE_PREFIX))}"
            f"\n\n{summary[first]}\n"
        )
    return tables


def policies_table() -> str:
    """The shipped policies' table, under its header line (the checkout's commit)."""
    return (
        f"{made_by('python -m flexarm_gym.scripts.list_policies', 'stdout', git_state(ROOT))}"
        f"\n\n{list_policies.table([])}"
    )


def replace_block(text: str, block: str) -> str:
    """``text`` with the lines between the leaderboard markers replaced by ``block``.

    Raises:
        ValueError: If the markers are missing or out of order.
    """
    start, end = text.find(README_START), text.find(README_END)
    if start < 0 or end < start:
        raise ValueError(f"the README has no {README_START} ... {README_END} block")
    head = text[: start + len(README_START)]
    return f"{head}\n{block.strip()}\n{text[end:]}"


def main(argv: list[str] | None = None) -> dict[str, str]:
    """Write docs/results/*.md and the README's leaderboard block; return the tables."""
    parser = _cli.parser(__doc__)
    parser.add_argument(
        "--compare", type=Path, default=ROOT / "results" / "compare",
        help="the comparison's output folder (default: results/compare)",
    )  # fmt: skip
    parser.add_argument(
        "--no-compare", action="store_true",
        help="leave the comparison's tables and the README's leaderboard as they are",
    )  # fmt: skip
    parser.add_argument(
        "--results", type=Path, default=ROOT / "results",
        help="the folder of the other commands' output folders (default: results)",
    )  # fmt: skip
    parser.add_argument("--docs", type=Path, default=ROOT / "docs", help="the documentation folder")
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md", help="the README")
    args = parser.parse_args(argv)
    tables = {} if args.no_compare else comparison_tables(args.compare)
    found, missing = command_tables(args.results)
    tables |= found
    tables["policies"] = policies_table()
    results = args.docs / "results"
    results.mkdir(parents=True, exist_ok=True)
    readme = None
    if not args.no_compare:
        readme = replace_block(args.readme.read_text(), tables["leaderboard"])
    for name, text in tables.items():
        (results / f"{name}.md").parent.mkdir(parents=True, exist_ok=True)
        (results / f"{name}.md").write_text(text)
        print(f"wrote {results / name}.md")
    for name in missing:
        folder, file, _ = COMMAND_TABLES[name]
        print(f"kept {results / name}.md: no finished run in {args.results / folder} ({file})")
    if readme is not None:
        args.readme.write_text(readme)
        print(f"wrote the leaderboard block of {args.readme}")
    return tables


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
