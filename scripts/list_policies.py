"""The shipped policies and how each was trained, as the README's markdown table.

    python -m flexarm_gym.scripts.list_policies

One row per policy folder of ``agents/policies`` (and of ``--policy-dirs``): its method,
flavour, training seed, steps, wall time and the git commit of the code it was trained with,
read from its ``config.json``; then the commands that trained each method's runs.
"""

from __future__ import annotations

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.evaluation import available_methods
from flexarm_gym.agents.learned import policy_record


def table(policy_dirs: list[str]) -> str:
    """The markdown table of every learned run, grouped by method."""
    records = [
        policy_record(run.folder)
        for runs in available_methods(policy_dirs).values()
        for run in runs
        if run.folder is not None
    ]
    lines = [
        "| policy | method | flavour | seed | steps | wall time | commit |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in records:
        wall = "" if r["wall_time_s"] is None else f"{r['wall_time_s']:.0f} s"
        commit = "" if r["commit"] is None else f"`{r['commit'][:10]}`"
        lines.append(
            f"| `{r['name']}` | {r['method']} | {r['flavour']} | {r['seed']} | "
            f"{r['timesteps']} | {wall} | {commit} |"
        )
    commands: dict[str, list[str]] = {}
    for r in records:
        known = commands.setdefault(r["method"], [])
        if r["command"] is not None and r["command"] not in known:
            known.append(r["command"])
    lines += ["", "Commands:", ""]
    lines += [f"* {method}: " + "; ".join(f"`{c}`" for c in cmds)
              for method, cmds in commands.items()]  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> str:
    """Print the table and return it."""
    parser = _cli.parser(__doc__)
    parser.add_argument(
        "--policy-dirs", nargs="*", default=[], help="further policy folders to list"
    )
    args = parser.parse_args(argv)
    text = table(args.policy_dirs)
    print(text, end="")
    return text


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
