"""
Check the package's docstrings with ament_pep257 and ament's convention.

The ROS 2 package test in the form of the ament template, with the package
directory taken from this file, so that it runs the same from the repository
root (``make test``) and from the package (``colcon test``).
"""
from pathlib import Path

from ament_pep257.main import main
import pytest

PACKAGE = Path(__file__).resolve().parent.parent


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257(capsys):
    rc = main(argv=[str(PACKAGE)])
    # ament_pep257's main returns only the code; it prints each error on stderr, then a count.
    errors = [line for line in capsys.readouterr().err.splitlines()
              if line and not line.endswith(' errors')]
    assert rc == 0, \
        'Found %d code style errors / warnings:\n' % len(errors) + \
        '\n'.join(errors)
