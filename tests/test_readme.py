"""The README's command lines and its table of shared options against the parsers: an option the README shows
must be one its command takes (a newcomer's read found `--sw-match-distance` listed for ascsw-run, which had none)."""
import re
from pathlib import Path

import pytest

from tests.cli.test_dialect import COMMANDS, parsers

README = Path(__file__).resolve().parents[1] / "README.md"
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
PASSED_THROUGH = {"--ros-args"}  # ROS 2's own arguments, handed to rclpy rather than parsed by ascsw-node


def options_of():
    """command ("export", "data topdown", ...) -> every option string its parser takes, hidden ones included."""
    return {name: {s for a in p._actions for s in a.option_strings} for name, p in parsers()}


def readme_command_lines():
    """(line number, command, options) for each command line in the README's shell blocks; a line indented
    under a command continues it (the synopses wrap)."""
    lines, out, in_block, shell = README.read_text().splitlines(), [], False, False
    current = None
    for number, line in enumerate(lines, 1):
        if line.startswith("```"):
            in_block, shell, current = not in_block, line.strip() == "```", None
            continue
        if not (in_block and shell):
            continue
        m = re.match(r"^(?:\$ )?ascsw-([a-z]+)(?: ([a-z]+))?", line)
        if m:
            name = m.group(1) if m.group(1) != "data" else f"data {m.group(2)}"
            current = (number, name, [])
            out.append(current)
        elif current is None or not line.startswith(" "):
            current = None
            continue
        current[2].extend(OPTION.findall(line.split("#")[0].split("->")[0]))
    return out


def test_the_readme_shows_commands_to_check():
    found = readme_command_lines()
    assert {name for _, name, _ in found} >= {"export", "run", "eval", "bench", "frontier", "train", "node"}
    assert sum(len(opts) for _, _, opts in found) > 40


@pytest.mark.parametrize("number, name, shown", readme_command_lines())
def test_every_option_on_a_readme_command_line_is_the_commands(number, name, shown):
    takes = options_of()[name]
    missing = sorted(set(shown) - takes - PASSED_THROUGH)
    assert not missing, f"README.md:{number}: ascsw-{name} takes no {', '.join(missing)}"


def shared_option_rows():
    """(line number, options, commands) for each row of the README's table of shared options."""
    rows = []
    for number, line in enumerate(README.read_text().splitlines(), 1):
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip().strip("|"))]
        if line.startswith("| `--") and len(cells) == 3:
            where = {w for w in re.findall(r"[a-z]+", cells[2]) if w in COMMANDS}
            rows.append((number, OPTION.findall(cells[0]), sorted(where)))
    return rows


def test_the_table_of_shared_options_is_found():
    rows = shared_option_rows()
    assert len(rows) >= 10 and all(opts and where for _, opts, where in rows)


@pytest.mark.parametrize("number, shown, where", shared_option_rows())
def test_every_shared_option_is_taken_where_the_table_says(number, shown, where):
    takes = options_of()
    for name in where:
        got = set().union(*(v for k, v in takes.items() if k == name or k.startswith(name + " ")))
        missing = sorted(set(shown) - got)
        assert not missing, f"README.md:{number}: the table says ascsw-{name} takes {', '.join(missing)}; it does not"
