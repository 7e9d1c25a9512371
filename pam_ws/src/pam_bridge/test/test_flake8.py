"""
Check the package with ament_flake8 and ament's configuration (lines <= 99).

The ROS 2 package test in the form of the ament template, with the package
directory taken from this file, so that it runs the same from the repository
root (``make test``) and from the package (``colcon test``).
"""
from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

PACKAGE = Path(__file__).resolve().parent.parent


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8(monkeypatch):
    # ament looks for AMENT_IGNORE markers under the working directory: keep it to the package.
    monkeypatch.chdir(PACKAGE)
    rc, errors = main_with_errors(argv=[str(PACKAGE)])
    assert rc == 0, \
        'Found %d code style errors / warnings:\n' % len(errors) + \
        '\n'.join(errors)
