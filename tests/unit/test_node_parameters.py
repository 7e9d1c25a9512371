"""The driver's, sim's, virtual_pic's and bridge's parameters come from one declaration each:
the README tables, `--help` and the plain virtual PIC program's defaults are those declarations."""
from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import pytest

from pam_bridge.settings import BridgeSettings
from pam_core.driver.config import DriverSettings
from pam_core.settings import help_text, markdown_table, specs
from pam_core.sim.settings import SimSettings, VirtualPicSettings

REPO = Path(__file__).resolve().parents[2]
SRC = REPO / "pam_ws" / "src"
PAM = REPO / ".venv" / "bin" / "pam"

NODES = [  # (package, executable, node name, settings, README)
    ("pam_driver", "driver", "driver", DriverSettings, SRC / "pam_driver" / "README.md"),
    ("pam_sim", "sim", "sim", SimSettings, SRC / "pam_sim" / "README.md"),
    ("pam_sim", "virtual_pic", "virtual_pic", VirtualPicSettings, SRC / "pam_sim" / "README.md"),
    ("pam_bridge", "bridge", "bridge", BridgeSettings, SRC / "pam_bridge" / "README.md"),
]
IDS = [exe for _, exe, *_ in NODES]


@pytest.mark.parametrize("package, exe, name, settings, readme", NODES, ids=IDS)
def test_the_readme_table_is_the_declaration(package, exe, name, settings, readme):
    table = markdown_table(settings)
    assert table in readme.read_text(), \
        f"{readme.relative_to(REPO)}: the {name} parameter table is not the declared one:\n{table}"


@pytest.mark.parametrize("package, exe, name, settings, readme", NODES, ids=IDS)
def test_help_lists_the_declared_parameters_without_starting_ros(package, exe, name,
                                                                 settings, readme):
    done = subprocess.run([str(PAM), "run", package, exe, "--help"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert help_text(settings, name) in done.stdout


def test_the_node_classes_carry_their_declarations():
    from pam_bridge.node import BridgeNode
    from pam_driver.driver_node import DriverNode
    from pam_sim.sim_node import SimNode
    from pam_sim.virtual_pic_node import VirtualPicNode

    assert (DriverNode.SETTINGS, DriverNode.NODE_NAME) == (DriverSettings, "driver")
    assert (SimNode.SETTINGS, SimNode.NODE_NAME) == (SimSettings, "sim")
    assert (VirtualPicNode.SETTINGS, VirtualPicNode.NODE_NAME) == (VirtualPicSettings,
                                                                   "virtual_pic")
    assert (BridgeNode.SETTINGS, BridgeNode.NODE_NAME) == (BridgeSettings, "bridge")


def test_pam_bridge_help_lists_every_parameter_and_its_options_are_declared_ones():
    from pam_bridge.cli import OPTIONS

    done = subprocess.run([str(PAM), "bridge", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert help_text(BridgeSettings, "bridge") in done.stdout
    assert set(OPTIONS) <= {s.name for s in specs(BridgeSettings)}


def test_the_plain_virtual_pic_program_takes_its_defaults_from_the_declaration():
    from pam_core.sim.virtual_pic import (NODE_ONLY, VirtualPicConfig, parse_args,
                                          settings_from_args)

    assert settings_from_args(parse_args([])) == VirtualPicSettings()
    config = VirtualPicConfig()
    declared = VirtualPicSettings()
    for field in dataclasses.fields(VirtualPicConfig):
        if field.name in ("loop_delay", "seed"):   # None there: the protocol's, unseeded
            continue
        assert getattr(config, field.name) == getattr(declared, field.name), field.name
    options = set(vars(parse_args([])))
    assert options == {s.name for s in specs(VirtualPicSettings)} - set(NODE_ONLY) | {"duration"}


def test_the_sim_measures_with_the_drivers_rate_filter_and_the_sets_rating():
    import inspect

    from pam_core.sim.sim_core import SimCore
    from pam_model.params import load_params

    assert inspect.signature(SimCore).parameters["rate_cutoff"].default \
        == DriverSettings().rate_filter_cutoff == SimSettings().rate_filter_cutoff
    rating = load_params().valve.max_pressure
    assert SimSettings().max_pressure == DriverSettings().max_pressure == rating
