"""docs/interfaces.md and the READMEs stay true: verbs, topics, links, the bring-up commands."""
from __future__ import annotations

import ast
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from pam_bringup import cli

REPO = Path(__file__).resolve().parents[2]
SRC = REPO / "pam_ws" / "src"
INTERFACES = REPO / "docs" / "interfaces.md"
README = REPO / "README.md"
PAM = REPO / ".venv" / "bin" / "pam"
GLOBAL_TOPICS = ("/diagnostics", "/clock")   # the only absolute names in the code


def markdown_files() -> list[Path]:
    listed = subprocess.run(["git", "ls-files", "*.md"], cwd=REPO, capture_output=True,
                            text=True, check=True).stdout.split()
    new = subprocess.run(["git", "ls-files", "--others", "--exclude-standard", "*.md"], cwd=REPO,
                         capture_output=True, text=True, check=True).stdout.split()
    return [REPO / name for name in listed + new if (REPO / name).is_file()]


def section(text: str, heading: str) -> str:
    """Return the text under a markdown heading, up to the next one of its level or higher."""
    match = re.search(rf"^(#+) {re.escape(heading)}.*$", text, re.M)
    assert match, f"no heading {heading!r}"
    level = len(match.group(1))
    rest = text[match.end():]
    end = re.search(rf"^#{{1,{level}}} ", rest, re.M)
    return rest[:end.start()] if end else rest


def table_rows(text: str) -> list[list[str]]:
    """Return the body rows of the first markdown table in ``text``, cells stripped."""
    rows = []
    for line in text.splitlines():
        if re.match(r"^\|[-| ]+\|$", line):
            continue          # the header's separator
        if line.startswith("|"):
            rows.append([c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]])
        elif rows:
            break
    return rows[1:]  # without the header


# ---------------------------------------------------------------- verbs

def documented_verbs(text: str) -> dict[str, set[str]]:
    """Return verb -> sub-verbs named in a `pam` table (`pam topic list`, `pam param get/set`)."""
    verbs: dict[str, set[str]] = {}
    for row in table_rows(text):
        cell = row[0].replace("\\|", "/")     # `pam param list\|get` in a table cell
        for verb, rest in re.findall(r"`pam ([a-z]+)((?: [a-z/]+)?)", cell):
            subs = verbs.setdefault(verb, set())
            if verb in ("topic", "param", "bag"):
                subs.update(w for w in rest.strip().split("/") if w)
    return verbs


def subcommands(verb: str) -> set[str] | None:
    if verb == "topic":
        from pam_bringup import topic
        parser = topic.build_parser()
    elif verb == "param":
        from pam_bringup import param
        parser = param.build_parser()
    elif verb == "bag":
        from pam_bag.cli import SUBVERBS
        return set(SUBVERBS)
    else:
        return None
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return set(action.choices)


@pytest.mark.parametrize("doc", [INTERFACES, README], ids=lambda p: p.name)
def test_every_verb_in_the_table_exists_and_every_verb_is_in_the_table(doc):
    heading = "The `pam` command"
    verbs = documented_verbs(section(doc.read_text(), heading))
    assert set(verbs) == set(cli.VERBS), (
        f"{doc.name}: documented but missing {sorted(set(verbs) - set(cli.VERBS))}, "
        f"built but undocumented {sorted(set(cli.VERBS) - set(verbs))}")
    for verb, subs in verbs.items():
        built = subcommands(verb)
        if built is not None:
            assert subs == built, f"{doc.name}: pam {verb} documents {sorted(subs)}, " \
                                  f"has {sorted(built)}"


# ---------------------------------------------------------------- topics

NODE_MODULES = {  # the publisher column's node names -> their source
    "driver": SRC / "pam_driver" / "pam_driver" / "driver_node.py",
    "sim": SRC / "pam_sim" / "pam_sim" / "sim_node.py",
    "virtual_pic": SRC / "pam_sim" / "pam_sim" / "virtual_pic_node.py",
    "tracker": SRC / "pam_controller" / "pam_controller" / "tracker_node.py",
    "bridge": SRC / "pam_bridge" / "pam_bridge" / "node.py",
}


def created_topics(path: Path) -> set[tuple[str, str, str]]:
    """(pub|sub, absolute name, type class) for each topic a node module creates."""
    found = set()
    for call in ast.walk(ast.parse(path.read_text())):
        if not isinstance(call, ast.Call):
            continue
        name = ast.unparse(call.func).split(".")[-1]
        args = call.args
        if name == "SubscriptionThread":
            args = args[1:]           # (node, Type, "topic", ...)
        if name not in ("create_publisher", "create_subscription", "SubscriptionThread"):
            continue
        if len(args) < 2 or not (isinstance(args[1], ast.Constant)
                                 and isinstance(args[1].value, str)):
            continue
        topic = args[1].value
        absolute = topic if topic.startswith("/") else "/" + topic
        found.add(("pub" if name == "create_publisher" else "sub", absolute,
                   ast.unparse(args[0]).split(".")[-1]))
    return found


def all_created() -> dict[str, set]:
    return {node: created_topics(path) for node, path in NODE_MODULES.items()}


def topic_rows(heading: str) -> list[tuple[str, str, list[str]]]:
    rows = table_rows(section(INTERFACES.read_text(), heading))
    out = []
    for topic, type_name, publishers, _meaning in rows:
        names = [n for n in re.findall(r"\b(\w+)\b", publishers.split("(")[0])
                 if n in NODE_MODULES]
        out.append((topic.strip("`"), type_name, names))
    return out


def test_every_topic_of_the_table_is_created_by_its_publishers():
    created = all_created()
    rows = topic_rows("Topics")
    assert len(rows) >= 10
    for topic, type_name, publishers in rows:
        type_class = type_name.split("/")[-1]
        if not publishers:   # published by tools and applications: a node must take it
            assert any(("sub", topic, type_class) in topics for topics in created.values()), \
                f"{topic}: neither published nor subscribed by a node of the suite"
        for node in publishers:
            assert ("pub", topic, type_class) in created[node], \
                f"{topic} ({type_class}): {node} ({NODE_MODULES[node].name}) does not publish it"


def test_every_topic_a_node_creates_is_in_a_table():
    documented = {topic for topic, _, _ in topic_rows("Topics")}
    for node, topics in all_created().items():
        for _kind, topic, _type in topics:
            assert topic in documented, f"{node} creates {topic}, which interfaces.md omits"


def test_topics_being_added_are_not_yet_created_and_names_are_relative():
    created = {topic for topics in all_created().values() for _k, topic, _t in topics}
    being_added = re.search(r"^#+ Being added", INTERFACES.read_text(), re.M)
    for topic, _type, _publishers in topic_rows("Being added") if being_added else []:
        assert topic not in created, f"{topic} is created now: move its row to the topics table"
    for path in NODE_MODULES.values():
        for _kind, topic, _type in created_topics(path):
            literal = f'"{topic}"' in path.read_text()
            assert not literal or topic in GLOBAL_TOPICS, \
                f"{path.name}: {topic} is absolute in the code (interfaces.md: relative names)"


# ---------------------------------------------------------------- links

LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(path):
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)   # not in code blocks
    for target in LINK.findall(text):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        resolved = (path.parent / target.split("#")[0]).resolve()
        assert resolved.exists(), f"{path.relative_to(REPO)}: link {target} does not resolve"


def test_the_docs_link_the_contract_instead_of_naming_a_missing_file():
    for path in (README, REPO / "docs" / "architecture.md",
                 SRC / "pam_driver" / "README.md", SRC / "pam_model" / "README.md"):
        text = path.read_text()
        assert "interfaces.md](" in text, f"{path.relative_to(REPO)} does not link the contract"
        assert "shared/docs/interfaces.md" not in text


def test_every_package_has_a_readme():
    for package in ("pam_bringup", "pam_ros"):
        assert (SRC / package / "README.md").is_file()


# ---------------------------------------------------------------- bring-up commands

def readme_commands(prefix: str) -> list[str]:
    """Indented command lines of the README that start with ``prefix``."""
    return [line.strip() for line in README.read_text().splitlines()
            if line.startswith("    ") and line.strip().startswith(prefix)]


def test_the_readme_calibrate_command_works_on_the_shipped_pairs(tmp_path):
    commands = readme_commands("pam calibrate ")
    assert commands, "the README shows no `pam calibrate` command"
    for command in commands:
        argv = shlex.split(command)
        assert "docs/pairs.csv" in argv
        argv[argv.index("-o") + 1] = str(tmp_path / "calibration.yaml")
        done = subprocess.run([str(PAM), *argv[1:]], cwd=REPO, capture_output=True, text=True,
                              timeout=120)
        assert done.returncode == 0, done.stderr
        assert "RMS residual" in done.stdout
        written = (tmp_path / "calibration.yaml").read_text()
        assert "calibration:" in written and "ros__parameters" in written


def test_the_readme_hand_command_is_a_valid_pub():
    """The pressure-by-hand line parses: topic, type and values fill the message."""
    from pam_bringup.message_fields import fill_message, parse_values
    from pam_ros.introspection import message_class

    commands = readme_commands("pam topic pub ")
    assert commands
    for command in commands:
        argv = shlex.split(command)[3:]
        topic_name, type_name, values = [a for a in argv if not a.startswith("-")][:3]
        assert topic_name == "/muscle/pressure_setpoint"
        msg = message_class(type_name)()
        fill_message(msg, parse_values(values))
        assert 0.0 < msg.fluid_pressure <= 6.0e5
